"""The vectorised build against a slow, obviously-correct dense loop over eq. (14)."""

import math

import numpy as np
import pytest

from torch_lbo import LocalizedLBO

PRESETS = {"regular": (0.2601, 1.7947), "unstructured": (0.0568, 0.9215)}


def all_pairs_distances(v, f, backend):
    """Full, untruncated distances by the most direct call of each library."""
    n = len(v)
    if backend == "euclidean":
        return np.linalg.norm(v[:, None] - v[None], axis=2)
    if backend == "heat":
        import potpourri3d as pp3d

        solver = pp3d.MeshHeatMethodDistanceSolver(v, f)
        return np.stack([solver.compute_distance(i) for i in range(n)])
    import pygeodesic.geodesic as pg

    alg = pg.PyGeodesicAlgorithmExact(v, f)
    return np.stack([alg.geodesicDistances(np.array([i]), None)[0] for i in range(n)])


def reference_operator(v, f, backend, preset, scale, eta=1e-4, rows=None):
    """Eq. (14) by loops: one row, one neighbour at a time."""
    n = len(v)
    rows = range(n) if rows is None else rows
    area = {}
    for a, b, c in f:
        s = 0.5 * np.linalg.norm(np.cross(v[b] - v[a], v[c] - v[a]))
        for p in (a, b, c):
            area[p] = area.get(p, 0.0) + s
    nbrs = {i: set() for i in range(n)}
    for a, b, c in f:
        for p, q in ((a, b), (b, c), (c, a)):
            nbrs[p].add(q)
            nbrs[q].add(p)
    beta, gamma = PRESETS[preset]
    if scale == "auto":
        scale = math.sqrt(sum(area.values()) / 3 / (4 * math.pi))
    total = sum(area.values()) / 3 / scale**2
    cen = sum(area[p] / 3 * v[p] for p in range(n)) / sum(area.values()) * 3
    l1 = sum(area[p] / 3 / scale**2 * np.abs(v[p] - cen) / scale for p in range(n))
    dist = all_pairs_distances(v, f, backend)
    L = np.zeros((len(rows), n))
    for i, x in enumerate(rows):
        d = np.mean([np.linalg.norm(v[x] - v[q]) for q in nbrs[x]])
        t = scale**2 * beta * (d / scale) ** gamma
        T = math.sqrt(sum((abs((v[x][c] - cen[c]) / scale) * total + l1[c]) ** 2 for c in range(3)))
        ts = t / scale**2
        r = scale * math.sqrt(max(-4 * ts * math.log(4 * math.pi * ts**2 * eta / T), 9 * ts))
        for p in range(n):
            if p != x and dist[x, p] <= r:
                L[i, p] = area[p] / 3 * math.exp(-(dist[x, p] ** 2) / (4 * t)) / (4 * math.pi * t**2)
        L[i, x] = -L[i].sum()
    return L


@pytest.mark.parametrize("backend", ["exact", "heat", "euclidean"])
@pytest.mark.parametrize("preset", ["unstructured", "regular"])
def test_matches_dense_loop_on_sphere(small_sphere, backend, preset):
    v, f = small_sphere
    op = LocalizedLBO(v, f, preset=preset, geodesic=backend, method="eq14")
    ref = reference_operator(v, f, backend, preset, "auto")
    got = op.matrix.to_dense().numpy()
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("backend", ["exact", "heat", "euclidean"])
def test_matches_dense_loop_on_open_irregular_patch_with_rows(bumpy_patch, backend):
    v, f = bumpy_patch
    rows = np.array([60, 5, 17, 60, 99])  # unsorted, repeated and boundary rows
    op = LocalizedLBO(v, f, preset="unstructured", scale=1.0, geodesic=backend, rows=rows, method="eq14")
    ref = reference_operator(v, f, backend, "unstructured", 1.0, rows=rows)
    got = op.matrix.to_dense().numpy()
    assert got.shape == (5, len(v))
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def test_rows_equal_the_full_operator_rows(bumpy_patch):
    v, f = bumpy_patch
    full = LocalizedLBO(v, f, method="eq14").matrix.to_dense()
    rows = np.array([3, 40, 77])
    part = LocalizedLBO(v, f, rows=rows, method="eq14").matrix.to_dense()
    assert part.shape == (3, len(v))
    assert np.array_equal(part.numpy(), full.numpy()[rows])
