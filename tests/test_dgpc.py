"""Compiled DGPC truncated balls (torch_lbo.geodesics.dgpc) against exact and analytic distances."""

import numba
import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import Delaunay

from torch_lbo.geodesics import dgpc
from torch_lbo.geodesics.dgpc import geodesic_distance_matrix, truncated_balls
from torch_lbo.mesh.geometry import unique_edges


def mean_edge(v, f):
    e = unique_edges(f)
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


def grid(n, lo=0.0, hi=1.0):
    """n x n vertices on [lo, hi]^2 (z = 0), split along one diagonal."""
    x, y = np.meshgrid(np.linspace(lo, hi, n), np.linspace(lo, hi, n), indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


@pytest.fixture(scope="module")
def random_flat():
    """Delaunay of random points in the unit square: flat, convex, many obtuse triangles."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 21)[:-1]
    border = np.concatenate(
        [
            np.column_stack([t, 0 * t]),
            np.column_stack([1 + 0 * t, t]),
            np.column_stack([1 - t, 1 + 0 * t]),
            np.column_stack([0 * t, 1 - t]),
        ]
    )
    p = np.concatenate([border, rng.uniform(0.02, 0.98, (900, 2))])
    f = Delaunay(p).simplices.astype(np.int64)
    return np.column_stack([p, np.zeros(len(p))]), f


def rows_of(indptr, indices, distances, i):
    return indices[indptr[i] : indptr[i + 1]], distances[indptr[i] : indptr[i + 1]]


def dijkstra_rows(v, f, sources):
    e = unique_edges(f)
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(v), len(v))).tocsr()
    return dijkstra(g, directed=False, indices=sources)


def test_flat_obtuse_mesh_matches_euclidean_and_beats_dijkstra(random_flat):
    v, f = random_flat
    p = v[:, :2]
    ab, bc, ca = (np.linalg.norm(p[f[:, i]] - p[f[:, j]], axis=1) for i, j in ((0, 1), (1, 2), (2, 0)))
    obtuse = (ab**2 + bc**2 < ca**2) | (bc**2 + ca**2 < ab**2) | (ca**2 + ab**2 < bc**2)
    assert obtuse.mean() > 0.2  # the mesh does exercise obtuse triangles
    h = mean_edge(v, f)
    r = 10 * h
    centre = np.linalg.norm(p - 0.5, axis=1) < 0.15
    sources = np.flatnonzero(centre)[:40]
    indptr, indices, distances = truncated_balls(v, f, sources, r)
    dj = dijkstra_rows(v, f, sources)
    worst, worst_dijkstra = 0.0, 0.0
    for i, s in enumerate(sources):
        cols, d = rows_of(indptr, indices, distances, i)
        exact = np.linalg.norm(p[cols] - p[s], axis=1)
        worst = max(worst, np.abs(d - exact).max())
        inside = np.flatnonzero(np.linalg.norm(p - p[s], axis=1) <= r)
        worst_dijkstra = max(worst_dijkstra, np.abs(dj[i, inside] - np.linalg.norm(p[inside] - p[s], axis=1)).max())
    tol = 0.005 * h  # measured: 1e-15 h (the flat metric is recovered exactly)
    assert worst <= tol
    assert worst_dijkstra > 10 * tol  # measured: 0.9 h; the tolerance tells DGPC from Dijkstra


def l_shape(n=25):
    """[0, 2]^2 minus the open quadrant (1, 2]^2, a flat non-convex domain with a reflex corner."""
    v, f = grid(n, 0.0, 2.0)
    c = v[f].mean(axis=1)
    f = f[~((c[:, 0] > 1) & (c[:, 1] > 1))]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used], remap[f]


def test_l_shape_goes_around_the_corner_like_pygeodesic():
    import pygeodesic.geodesic as pg

    v, f = l_shape()
    h = mean_edge(v, f)
    s = int(np.argmin(np.linalg.norm(v - [1.75, 0.5, 0], axis=1)))  # lower-right arm
    r = 2.5
    indptr, indices, distances = truncated_balls(v, f, [s], r)
    cols, d = rows_of(indptr, indices, distances, 0)
    exact, _ = pg.PyGeodesicAlgorithmExact(v, f.astype(np.int32)).geodesicDistances(np.array([s], np.int32), None)
    # behind a reflex boundary corner the geodesic goes through the corner vertex, which
    # becomes a pseudo-source: measured 0.013 h (0.40 h without pseudo-sources), never too short
    err = d - exact[cols]
    assert err.max() <= 0.02 * h
    assert err.min() >= -0.01 * h
    # behind the corner the geodesic is clearly longer than the chord: a shortcut through the
    # hole (ignoring the boundary) would be 1.2 h too short and fail the bound above
    chord = np.linalg.norm(v[cols] - v[s], axis=1)
    assert (exact[cols] - chord > 0.1).sum() > 10
    # everything exactly inside (with a margin) is present
    assert np.isin(np.flatnonzero(exact <= r * (1 - 1e-3)), cols).all()


def test_against_pygeodesic_on_a_curved_closed_mesh():
    import pygeodesic.geodesic as pg

    m = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(m.vertices) * [1.0, 0.6, 0.4]
    f = np.asarray(m.faces)
    h = mean_edge(v, f)
    r = 8 * h
    sources = np.arange(0, len(v), 41)
    indptr, indices, distances = truncated_balls(v, f, sources, r)
    alg = pg.PyGeodesicAlgorithmExact(v, f.astype(np.int32))
    dj = dijkstra_rows(v, f, sources)
    worst, worst_dijkstra = 0.0, 0.0
    for i, s in enumerate(sources):
        exact, _ = alg.geodesicDistances(np.array([s], np.int32), None)
        cols, d = rows_of(indptr, indices, distances, i)
        assert cols[0] <= s <= cols[-1]
        assert d[cols == s][0] == 0.0
        assert np.all(np.diff(cols) > 0)
        assert np.all(d <= r)
        assert cols.dtype == np.int32
        # (errors are two-sided since dgpc4: a vertex up to ~0.03 h inside r may be left out)
        assert np.isin(np.flatnonzero(exact <= r - 0.05 * h), cols).all()
        worst = max(worst, np.abs(d - exact[cols]).max())
        worst_dijkstra = max(worst_dijkstra, np.abs(dj[i, cols] - exact[cols]).max())
    assert worst <= 0.06 * h  # measured 0.033 h on this coarse (642 vertices) ellipsoid (0.11 h before dgpc4)
    assert worst_dijkstra > 0.5 * h  # measured 3.1 h


def test_steep_graph_surface_does_not_run_short():
    """The benchmark's steep height field (a 45 x 45 corner of its 203 x 203 grid) against MMP.

    Before the carried virtual sources (dgpc4) the trilateration across ridges of the distance
    made it up to 0.109 h too short here; now 0.008 h. The overestimate behind saddles was up to
    0.083 h until the saddle windows (dgpc5): now 0.035 h. Windows 8 triangles deep instead of 3
    (dgpc6): mean error 0.00186 -> 0.00142 h, entries more than 0.02 h long 312 -> 84. The
    corrected ridge raise (dgpc7): max 0.033 h, mean 0.00137 h, 68 entries more than 0.02 h long.
    """
    import pygeodesic.geodesic as pg

    n, m = 203, 45
    x, y = np.meshgrid(np.arange(m) / (n - 1), np.arange(m) / (n - 1), indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), 0.08 * (np.sin(6 * np.pi * x) * np.sin(6 * np.pi * y)).ravel()])
    idx = np.arange(m * m).reshape(m, m)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    h = mean_edge(v, f)
    sources = idx[8:37:4, 8:37:4].ravel()
    # (DGPC's own rows: by default rows with saddles are recomputed exactly, see test_windows.py)
    indptr, indices, distances = truncated_balls(v, f, sources, 11 * h, exact_saddle_rows=False)
    alg = pg.PyGeodesicAlgorithmExact(v, f.astype(np.int32))
    errors = []
    for i, s in enumerate(sources):
        exact, _ = alg.geodesicDistances(np.array([s], np.int32), None)
        cols, dd = rows_of(indptr, indices, distances, i)
        errors.append((dd - exact[cols]) / h)
    errors = np.concatenate(errors)
    assert -errors.min() <= 0.02  # measured 0.008 h (0.109 h before dgpc4)
    assert errors.max() <= 0.05  # measured 0.035 h (0.083 h before the saddle windows of dgpc5)
    assert np.abs(errors).mean() <= 0.0016  # measured 0.00142 h (0.00186 h with windows 3 deep)
    assert (errors > 0.02).sum() <= 150  # measured 84 (312 with windows 3 deep)


def test_steep_graph_ridge_raise_does_not_drift():
    """Row 30068 of the benchmark's steep graph (grid vertex (148, 24)), on a block around it.

    Behind a bump the carried sources overestimate their neighbours sideways and the ridge
    raise took their lesser value step after step: +0.038 h (main up to dgpc6). With the raise
    lowered where both sources overestimate the vertex behind the edge (dgpc7): +0.021 h.
    """
    import pygeodesic.geodesic as pg

    n, (si, sj) = 203, (148, 24)
    i = np.arange(si - 28, si + 28)
    j = np.arange(0, sj + 28)
    x, y = np.meshgrid(i / (n - 1), j / (n - 1), indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), 0.08 * (np.sin(6 * np.pi * x) * np.sin(6 * np.pi * y)).ravel()])
    idx = np.arange(x.size).reshape(x.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    h = mean_edge(v, f)
    s = idx[28, sj]
    indptr, indices, distances = truncated_balls(v, f, np.array([s]), 11 * h, exact_saddle_rows=False)
    exact, _ = pg.PyGeodesicAlgorithmExact(v, f.astype(np.int32)).geodesicDistances(np.array([s], np.int32), None)
    errors = (distances - exact[indices]) / h
    assert errors.max() <= 0.03  # measured 0.021 h (0.038 h before dgpc7)
    assert -errors.min() <= 0.01  # measured 0.006 h (0.001 h before dgpc7)


def test_fan_angles_are_the_angle_sums():
    from torch_lbo.geodesics._dgpc_fans import fan_columns

    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(m.vertices) * [1.0, 0.6, 0.4], np.asarray(m.faces, dtype=np.int64)
    face_len, _ = dgpc._face_geometry(v, f)
    cols, vfan = fan_columns(f, face_len, np.argsort(f.ravel(), kind="stable"), len(v))
    total = vfan[:, 0]
    assert np.all(total > 0)  # closed fans everywhere
    assert np.isclose((2 * np.pi - total).sum(), 4 * np.pi)  # Gauss-Bonnet
    assert np.allclose(vfan[:, 1:], np.column_stack([np.cos(total), np.sin(total)]))
    codes = cols.reshape(-1, 4, 3)[..., 0]  # tau (phi + 1) of the four edges of each wedge
    assert np.all(np.abs(codes) >= 1.0) and np.all(np.abs(codes) - 1.0 <= total.max() + 1e-5)
    phi = np.abs(codes) - 1.0
    assert np.allclose(cols.reshape(-1, 4, 3)[..., 1], np.cos(phi), atol=1e-5)
    # an open fan (one triangle): no wrap-around
    _, vfan = fan_columns(np.array([[0, 1, 2]]), np.ones((1, 3)), np.arange(3), 3)
    assert np.all(vfan[:, 0] == -1.0)
    # a non-manifold hinge vertex (three sheets on one edge): no fan at all
    hinge = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])
    _, vfan = fan_columns(hinge, np.ones((3, 3)), np.argsort(hinge.ravel(), kind="stable"), 5)
    assert vfan[0, 0] == 0.0 and vfan[1, 0] == 0.0 and np.all(vfan[2:, 0] == -1.0)


def test_great_circle_distances_on_a_fine_sphere():
    m = trimesh.creation.icosphere(subdivisions=4)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    r = 0.5
    sources = np.arange(0, len(v), 257)
    indptr, indices, distances = truncated_balls(v, f, sources, r)
    for i, s in enumerate(sources):
        cols, d = rows_of(indptr, indices, distances, i)
        great = np.arccos(np.clip(v[cols] @ v[s], -1, 1))
        # the polyhedral sphere is slightly smaller than the round one: chords < arcs
        np.testing.assert_allclose(d, great, atol=0.01 * r)


def test_components_touching_in_space_are_never_mixed():
    v1, f1 = grid(12)
    v2 = v1 + [0.5, 0.0, 1e-9]  # overlapping in space, not connected
    v, f = np.concatenate([v1, v2]), np.concatenate([f1, f1 + len(v1)])
    sources = np.array([0, 70, len(v1) + 5, len(v1) + 70])
    indptr, indices, _ = truncated_balls(v, f, sources, 2.0)
    for i, s in enumerate(sources):
        cols = indices[indptr[i] : indptr[i + 1]]
        assert ((cols < len(v1)) == (s < len(v1))).all()
        assert len(cols) == len(v1)  # the whole own component


def test_threads_give_bitwise_identical_results(random_flat):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two Numba threads")
    v, f = random_flat
    sources = np.arange(len(v))[::-1]
    radii = np.linspace(0.05, 0.2, len(v))
    a = truncated_balls(v, f, sources, radii, threads=1)
    b = truncated_balls(v, f, sources, radii, threads=2)
    for x, y in zip(a, b, strict=True):
        assert x.dtype == y.dtype
        assert np.array_equal(x, y)
    # the same rows computed in other blocks (another order, a subset) are bitwise the same too
    sub = truncated_balls(v, f, sources[5:9], radii[5:9], threads=2)
    for k in range(4):
        assert np.array_equal(rows_of(*a, 5 + k)[1], rows_of(*sub, k)[1])


def test_overflowing_rows_are_rerun(monkeypatch, random_flat):
    v, f = random_flat
    sources = np.arange(0, len(v), 7)
    want = truncated_balls(v, f, sources, 0.15)
    monkeypatch.setattr(dgpc, "_capacity_guess", lambda *a: 3)
    got = truncated_balls(v, f, sources, 0.15)
    for x, y in zip(want, got, strict=True):
        assert np.array_equal(x, y)


def test_zero_radius_repeated_sources_and_one_ring():
    v, f = grid(6)
    indptr, indices, distances = truncated_balls(v, f, [3, 3, 14], [0.0, 0.0, 0.3])
    assert indptr.tolist()[:3] == [0, 1, 2]
    assert indices[:2].tolist() == [3, 3]
    assert distances[:2].tolist() == [0, 0]
    cols, d = rows_of(indptr, indices, distances, 2)
    ring = np.unique(f[(f == 14).any(1)])
    chord = np.linalg.norm(v - v[14], axis=1)
    assert np.array_equal(cols, np.flatnonzero(chord <= 0.3))  # flat: the Euclidean disc
    assert np.isin(ring, cols).all()
    np.testing.assert_allclose(d, chord[cols], rtol=1e-14, atol=0)  # one ring: edge lengths; beyond: unfolded
    assert truncated_balls(v, f, np.zeros(0, np.int64), 1.0)[0].tolist() == [0]


def test_non_manifold_edge_does_not_crash():
    """Three flat sheets hinged on one edge: each sheet gets its own unfolded distances."""
    v0, f0 = grid(6)  # hinge: x = 0 column, vertices 0..5
    sheets_v, sheets_f = [v0], [f0]
    for angle in (2 * np.pi / 3, 4 * np.pi / 3):
        rot = v0.copy()
        rot[:, 0], rot[:, 2] = v0[:, 0] * np.cos(angle), v0[:, 0] * np.sin(angle)
        remap = np.arange(len(v0)) + sum(len(x) for x in sheets_v) - 6
        remap[:6] = np.arange(6)  # share the hinge vertices
        sheets_v.append(rot[6:])
        sheets_f.append(remap[f0])
    v, f = np.concatenate(sheets_v), np.concatenate(sheets_f)
    indptr, indices, distances = truncated_balls(v, f, [2, 20], 0.9)
    cols, d = rows_of(indptr, indices, distances, 1)  # source on sheet 0, off the hinge
    # a vertex at the same (u, w) on another sheet: distance through the hinge, by unfolding
    src_u = v[20, [0, 1]]
    for sheet in (1, 2):
        base = len(v0) + (sheet - 1) * (len(v0) - 6)
        k = base + 20 - 6
        if k in cols:
            unfolded = np.hypot(src_u[0] + np.hypot(v[k, 0], v[k, 2]), src_u[1] - v[k, 1])
            assert d[np.searchsorted(cols, k)] == pytest.approx(unfolded, abs=0.05 * 0.2)
    assert np.all(np.isfinite(distances))


def test_distance_matrix_keeps_the_explicit_diagonal(random_flat):
    v, f = random_flat
    m = geodesic_distance_matrix(v, f, 0.1)
    assert isinstance(m, sp.csr_matrix)
    assert m.shape == (len(v), len(v))
    assert m.has_sorted_indices
    indptr, indices, distances = truncated_balls(v, f, np.arange(len(v)), 0.1)
    assert np.array_equal(m.indptr, indptr)
    assert np.array_equal(m.indices, indices)
    assert m.nnz == len(distances)  # the zero diagonal is stored
    assert np.all(m.diagonal() == 0)
    rows = geodesic_distance_matrix(v, f, 0.1, sources=[4, 9])
    assert rows.shape == (2, len(v))
    assert np.array_equal(rows[1].indices, indices[indptr[9] : indptr[10]])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"vertices": np.zeros((4, 2))}, "vertices"),
        ({"vertices": np.full((4, 3), np.nan)}, "vertices"),
        ({"faces": np.zeros((2, 4), np.int64)}, "faces"),
        ({"faces": np.array([[0, 1, 9]])}, "faces"),
        ({"faces": np.array([[0.0, 1.0, 2.0]])}, "faces"),
        ({"sources": np.array([[0]])}, "sources"),
        ({"sources": np.array([4])}, "sources"),
        ({"sources": np.array([-1])}, "sources"),
        ({"radii": np.array([1.0, 2.0])}, "radii"),
        ({"radii": -1.0}, "radii"),
        ({"radii": np.inf}, "radii"),
        ({"threads": 0}, "threads"),
        ({"threads": 1.5}, "threads"),
    ],
)
def test_bad_inputs_raise(kwargs, match):
    args = {"vertices": np.eye(4, 3), "faces": np.array([[0, 1, 2], [0, 2, 3]]), "sources": np.array([0]), "radii": 1.0}
    threads = kwargs.pop("threads", None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        truncated_balls(args["vertices"], args["faces"], args["sources"], args["radii"], threads=threads)


@pytest.mark.parametrize("workers", [1, 2])
def test_dgpc_backend_equals_truncated_balls_bitwise(random_flat, workers):
    from torch_lbo.geodesics import BACKENDS, truncated_distances

    assert "dgpc" in BACKENDS
    v, f = random_flat
    r = 6 * mean_edge(v, f)
    sources = np.arange(0, len(v), 2)  # 460 sources: over the runner's parallel threshold
    truncated_balls(v, f, sources[:4], r)  # the parent has used the kernels before forking
    indptr, indices, distances = truncated_balls(v, f, sources, r)
    got = truncated_distances(v, f, sources, np.full(len(sources), r), geodesic="dgpc", workers=workers, progress=False)
    assert np.array_equal(got.indptr, indptr)
    assert np.array_equal(got.indices, indices)
    assert np.array_equal(got.distances, distances)  # bitwise, whatever the workers


def test_fork_safe_kernel_is_bitwise_identical(random_flat):
    v, f = random_flat
    r = 6 * mean_edge(v, f)
    sources = np.arange(0, len(v), 7)
    a = truncated_balls(v, f, sources, r, threads=1)
    b = truncated_balls(v, f, sources, r, fork_safe=True)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)


_FORKED = {}


def _forked_balls(sources, r):
    return _FORKED["backend"].balls(sources, np.full(len(sources), r))


def test_dgpc_backend_in_a_forked_process_is_bitwise_identical(random_flat):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from torch_lbo.geodesics import BACKENDS

    v, f = random_flat
    r = 6 * mean_edge(v, f)
    sources = np.arange(0, len(v), 5)
    backend = BACKENDS["dgpc"](v, f, np.zeros(len(v), np.int64))
    here = backend.balls(sources, np.full(len(sources), r))  # the parent uses the threading layer first
    _FORKED["backend"] = backend
    with ProcessPoolExecutor(1, mp_context=mp.get_context("fork")) as pool:
        there = pool.submit(_forked_balls, sources, r).result()  # serial kernel: no OpenMP abort
    _FORKED.clear()
    for (c1, d1), (c2, d2) in zip(here, there, strict=True):
        assert np.array_equal(c1, c2)
        assert np.array_equal(d1, d2)
        assert c1.dtype == np.int64
