"""Exact window propagation (torch_lbo.geodesics.windows) against analytic and MMP distances."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import Delaunay
from test_dgpc import grid, l_shape, mean_edge, rows_of

from torch_lbo.geodesics import windows
from torch_lbo.geodesics.dgpc import truncated_balls
from torch_lbo.geodesics.windows import exact_geodesic_matrix, exact_truncated_balls, window_mesh


@pytest.fixture(scope="module")
def random_flat():
    """Delaunay of random points in a disc: flat, convex, with obtuse and sliver triangles."""
    rng = np.random.default_rng(7)
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    p = np.concatenate([np.column_stack([np.cos(t), np.sin(t)]), rng.uniform(-0.7, 0.7, (700, 2))])
    return np.column_stack([p, np.zeros(len(p))]), Delaunay(p).simplices.astype(np.int64)


def steep_graph(m=45, n=203):
    """A corner of the benchmark's steep height field z = 0.08 sin(6 pi x) sin(6 pi y): saddles."""
    x, y = np.meshgrid(np.arange(m) / (n - 1), np.arange(m) / (n - 1), indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), 0.08 * (np.sin(6 * np.pi * x) * np.sin(6 * np.pi * y)).ravel()])
    idx = np.arange(m * m).reshape(m, m)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]), idx


def assert_exact_balls(v, f, sources, r, exact_rows, tol):
    """Rows of exact_truncated_balls equal the reference distances (to tol) and hold every d <= r."""
    indptr, indices, distances = exact_truncated_balls(v, f, sources, r)
    for i, ref in enumerate(exact_rows):
        cols, d = rows_of(indptr, indices, distances, i)
        assert np.all(np.diff(cols) > 0) and cols.dtype == np.int32
        assert d[cols == sources[i]][0] == 0.0
        np.testing.assert_allclose(d, ref[cols], rtol=0, atol=tol, err_msg=f"row {i} (source {sources[i]})")
        inside = np.flatnonzero(ref <= r - tol)
        assert np.isin(inside, cols).all(), f"row {i}: vertices inside r missing"
        assert np.all(d <= r)


def test_flat_obtuse_mesh_is_euclidean_to_rounding(random_flat):
    v, f = random_flat  # convex, flat: geodesic = chord
    sources = np.arange(0, len(v), 37)
    chords = [np.linalg.norm(v - v[s], axis=1) for s in sources]
    assert_exact_balls(v, f, sources, 0.3, chords, 1e-12)


def test_l_shape_is_the_analytic_distance_around_the_corner():
    v, f = l_shape()
    s = int(np.argmin(np.linalg.norm(v - [1.75, 0.5, 0], axis=1)))
    corner = np.array([1.0, 1.0, 0.0])
    # the straight segment is blocked where it passes through the removed open quadrant
    t = np.linspace(0.0, 1.0, 2001)[:, None, None]
    pts = v[s][None, None, :] * (1 - t) + v[None, :, :] * t
    blocked = ((pts[..., 0] > 1 + 1e-9) & (pts[..., 1] > 1 + 1e-9)).any(axis=0)
    ref = np.where(
        blocked, np.linalg.norm(v[s] - corner) + np.linalg.norm(v - corner, axis=1), np.linalg.norm(v - v[s], axis=1)
    )
    assert blocked.sum() > 50  # the corner matters
    assert_exact_balls(v, f, np.array([s]), 2.5, [ref], 1e-12)


@pytest.mark.parametrize("mesh", ["ellipsoid", "steep graph"])
def test_equals_pygeodesic_on_curved_meshes(mesh):
    import pygeodesic.geodesic as pg

    if mesh == "ellipsoid":
        m = trimesh.creation.icosphere(subdivisions=3)
        v, f = np.asarray(m.vertices) * [1.0, 0.6, 0.4], np.asarray(m.faces)
        sources = np.arange(0, len(v), 41)
    else:
        v, f, idx = steep_graph()
        sources = idx[8:37:7, 8:37:7].ravel()
    h = mean_edge(v, f)
    alg = pg.PyGeodesicAlgorithmExact(v, f.astype(np.int32))
    ref = [alg.geodesicDistances(np.array([s], np.int32), None)[0] for s in sources]
    # DGPC on the steep graph is up to 0.035 h off (test_dgpc); the windows are exact
    assert_exact_balls(v, f, sources, 11 * h, ref, 1e-9 * h)


def test_degenerate_face_is_crossed_as_a_segment():
    # the unit square, its diagonal split at m = (0.3, 0.3) by a zero-area face (p0, p2, m)
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.3, 0.3, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 4], [0, 4, 3], [4, 2, 3]])
    indptr, indices, distances = exact_truncated_balls(v, f, np.arange(5), 2.0)
    for s in range(5):
        cols, d = rows_of(indptr, indices, distances, s)
        np.testing.assert_allclose(d, np.linalg.norm(v[cols] - v[s], axis=1), atol=1e-12, err_msg=f"source {s}")
    assert (indptr[1:] - indptr[:-1] == 5).all()


def test_non_manifold_hinge_is_unfolded_onto_every_sheet():
    """Three flat sheets on one edge: across the hinge the distance is that of the unfolding."""
    v0, f0 = grid(6)
    sheets_v, sheets_f = [v0], [f0]
    for angle in (2 * np.pi / 3, 4 * np.pi / 3):
        rot = v0.copy()
        rot[:, 0], rot[:, 2] = v0[:, 0] * np.cos(angle), v0[:, 0] * np.sin(angle)
        remap = np.arange(len(v0)) + sum(len(x) for x in sheets_v) - 6
        remap[:6] = np.arange(6)
        sheets_v.append(rot[6:])
        sheets_f.append(remap[f0])
    v, f = np.concatenate(sheets_v), np.concatenate(sheets_f)
    s = 20  # on sheet 0, off the hinge (x = 0)
    along = np.hypot(v[:, 0], v[:, 2])  # distance from the hinge within each sheet
    ref = np.hypot(v[s, 0] + along, v[s, 1] - v[:, 1])
    ref[: len(v0)] = np.linalg.norm(v0 - v0[s], axis=1)  # its own sheet: flat
    assert_exact_balls(v, f, np.array([s]), 3.0, [ref], 1e-12)


def test_pseudo_sources_are_saddles_boundaries_and_non_manifold_vertices():
    v, f, idx = steep_graph(20)
    rec, tw_ptr, tw_idx, vo_ptr, vo_he, pseudo, phi, fan_total = window_mesh(v, f.astype(np.int64))
    border = np.zeros(idx.shape, dtype=bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    assert pseudo[idx[border]].all()
    # interior: exactly the vertices whose angle sum exceeds 2 pi
    e0 = [np.linalg.norm(v[f[:, (k + 1) % 3]] - v[f[:, k]], axis=1) for k in range(3)]
    ang = np.zeros(len(v))
    for k in range(3):
        a, b, c = e0[k], e0[(k + 2) % 3], e0[(k + 1) % 3]  # at corner k: sides k->k+1, k+2->k; opposite
        np.add.at(ang, f[:, k], np.arccos(np.clip((a**2 + b**2 - c**2) / (2 * a * b), -1, 1)))
    inner = idx[~border]
    assert np.array_equal(pseudo[inner], ang[inner] > 2 * np.pi + 1e-9)
    assert 0 < pseudo[inner].sum() < len(inner)
    # each halfedge of the grid's interior has one twin
    assert (np.diff(tw_ptr) <= 1).all() and (rec[:, 6] >= -1).all()


def test_components_touching_in_space_are_never_mixed():
    v0, f0 = grid(8)
    v1 = v0 + [0.0, 0.0, 1e-9]  # a copy 1e-9 above: never reached from the first
    v, f = np.concatenate([v0, v1]), np.concatenate([f0, f0 + len(v0)])
    indptr, indices, _ = exact_truncated_balls(v, f, [0, len(v0)], 5.0)
    assert (indices[: indptr[1]] < len(v0)).all() and (indices[indptr[1] :] >= len(v0)).all()
    assert indptr[1] == len(v0) and indptr[2] - indptr[1] == len(v0)


def test_threads_serial_kernel_and_overflowing_rows_are_bitwise_identical(monkeypatch):
    v, f, _ = steep_graph(30)
    r = 8 * mean_edge(v, f)
    one = exact_truncated_balls(v, f, np.arange(len(v)), r, threads=1)
    two = exact_truncated_balls(v, f, np.arange(len(v)), r, threads=2)
    serial = exact_truncated_balls(v, f, np.arange(len(v)), r, fork_safe=True)
    monkeypatch.setattr(windows, "_capacity", lambda *a: 3)  # every row overflows its slot
    small = exact_truncated_balls(v, f, np.arange(len(v)), r)
    for other in (two, serial, small):
        for x, y in zip(one, other, strict=True):
            assert np.array_equal(x, y)


def test_truncated_balls_recomputes_exactly_the_rows_with_saddles():
    import pygeodesic.geodesic as pg

    v, f, idx = steep_graph()
    h = mean_edge(v, f)
    sources = idx[8:37:4, 8:37:4].ravel()
    hybrid = truncated_balls(v, f, sources, 11 * h)
    exact = exact_truncated_balls(v, f, sources, 11 * h)
    for x, y in zip(hybrid, exact, strict=True):
        assert np.array_equal(x, y)  # every row of this graph holds saddles
    alg = pg.PyGeodesicAlgorithmExact(v, f.astype(np.int32))
    s = sources[0]
    ref = alg.geodesicDistances(np.array([s], np.int32), None)[0]
    cols, d = rows_of(*hybrid, 0)
    assert np.abs(d - ref[cols]).max() <= 1e-9 * h  # DGPC alone: up to 0.035 h here
    # a smooth convex mesh has no saddle: DGPC alone, bitwise
    m = trimesh.creation.icosphere(subdivisions=4)
    vs, fs = np.asarray(m.vertices) * [1.0, 0.6, 0.3], np.asarray(m.faces)
    r = 6 * mean_edge(vs, fs)
    for x, y in zip(
        truncated_balls(vs, fs, np.arange(0, len(vs), 7), r),
        truncated_balls(vs, fs, np.arange(0, len(vs), 7), r, exact_saddle_rows=False),
        strict=True,
    ):
        assert np.array_equal(x, y)


def test_saddle_rows_bound_the_excess_in_the_euclidean_ball(random_flat, monkeypatch):
    v, f = random_flat
    rng = np.random.default_rng(3)
    excess = np.where(rng.uniform(size=len(v)) < 0.05, rng.uniform(0, 1e-3, len(v)), -1e-3)
    sources, radii = np.arange(0, len(v), 3), rng.uniform(0.05, 0.3, (len(v) + 2) // 3)
    h = mean_edge(v, f)
    got = windows.saddle_rows(v, sources, radii, excess, h)
    bound = [
        radii[i] * excess[(np.linalg.norm(v - v[s], axis=1) <= radii[i]) & (excess > 0)].sum()
        for i, s in enumerate(sources)
    ]
    want = np.flatnonzero(np.array(bound) > windows.SADDLE_BOUND * h)
    assert np.array_equal(got, want) and 0 < len(want) < len(sources)
    assert len(windows.saddle_rows(v, sources, radii, np.minimum(excess, 0.0), h)) == 0
    monkeypatch.setattr(windows, "_SADDLE_CHUNK", 7)  # chunks of the query: same rows
    assert np.array_equal(windows.saddle_rows(v, sources, radii, excess, h), want)


def test_truncated_balls_merges_exact_and_dgpc_rows_in_order(random_flat, monkeypatch):
    from torch_lbo.geodesics import dgpc

    v, f = random_flat
    sources = np.arange(60)
    chosen = np.array([0, 7, 8, 30, 59])
    monkeypatch.setattr(dgpc, "saddle_rows", lambda *a: chosen)
    mixed = truncated_balls(v, f, sources, 0.2)
    exact = exact_truncated_balls(v, f, sources, 0.2)
    alone = truncated_balls(v, f, sources, 0.2, exact_saddle_rows=False)
    for i in range(60):
        got = rows_of(*mixed, i)
        want = rows_of(*(exact if i in chosen else alone), i)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]), i
    monkeypatch.setattr(dgpc, "saddle_rows", lambda *a: sources)  # every row exact
    for x, y in zip(truncated_balls(v, f, sources, 0.2), exact, strict=True):
        assert np.array_equal(x, y)


def test_distance_matrix_and_bad_inputs(random_flat):
    v, f = random_flat
    m = exact_geodesic_matrix(v, f, 0.1)
    assert m.shape == (len(v), len(v)) and m.has_sorted_indices
    assert m.nnz == exact_truncated_balls(v, f, None, 0.1)[0][-1]  # the zero diagonal is stored
    with pytest.raises(ValueError, match="faces"):
        exact_truncated_balls(v, f + len(v), [0], 0.1)
    with pytest.raises(ValueError, match="radii"):
        exact_truncated_balls(v, f, [0, 1], [0.1, -1.0])
    with pytest.raises(ValueError, match="threads"):
        exact_truncated_balls(v, f, [0], 0.1, threads=0)


def test_balls_too_large_for_memory_are_refused_before_any_work(random_flat, monkeypatch):
    v, f = random_flat
    monkeypatch.setattr(windows, "available_memory", lambda: 10_000)
    with pytest.raises(MemoryError, match="exact_saddle_rows=False"):
        exact_truncated_balls(v, f, [0, 1], 5.0)


def test_windows_backend_gives_eq14_the_exact_backends_operator():
    from torch_lbo import mean_curvature_normal
    from torch_lbo.experiments import (
        SURFACES,
        TABLE1_INTERVALS,
        graph_vertices,
        grid_points,
        regular_grid,
        table1_points,
    )
    from torch_lbo.geodesics import BACKENDS, truncated_distances

    assert "windows" in BACKENDS
    uv, faces = regular_grid(TABLE1_INTERVALS[1])
    rows = grid_points(uv, table1_points())
    v = graph_vertices(SURFACES["F6"], uv)
    balls = {
        g: truncated_distances(v, faces, rows, np.full(len(rows), 0.3), g, workers=2) for g in ("exact", "windows")
    }
    assert np.array_equal(balls["exact"].indptr, balls["windows"].indptr)
    assert np.array_equal(balls["exact"].indices, balls["windows"].indices)
    np.testing.assert_allclose(balls["windows"].distances, balls["exact"].distances, rtol=0, atol=1e-10)
    hn = {
        g: mean_curvature_normal(v, faces, method="eq14", preset="regular", scale=1.0, rows=rows, geodesic=g).numpy()
        for g in ("exact", "windows")
    }
    np.testing.assert_allclose(hn["windows"], hn["exact"], rtol=1e-8, atol=1e-8)


_FORKED = {}


def _forked_balls(sources, r):
    return _FORKED["backend"].balls(sources, np.full(len(sources), r))


@pytest.mark.parametrize("name", ["windows", "dgpc"])
def test_backends_in_a_forked_process_on_saddles_are_bitwise_identical(name):
    """The steep graph: "dgpc" sends most of its rows to the windows (the window kernels in a fork)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from torch_lbo.geodesics import BACKENDS

    v, f, idx = steep_graph(30)
    r = 6 * mean_edge(v, f)
    sources = idx[5:25:3, 5:25:3].ravel()
    backend = BACKENDS[name](v, f, np.zeros(len(v), np.int64))
    here = backend.balls(sources, np.full(len(sources), r))  # the parent uses the threading layer first
    _FORKED["backend"] = backend
    with ProcessPoolExecutor(1, mp_context=mp.get_context("fork")) as pool:
        there = pool.submit(_forked_balls, sources, r).result()  # serial kernels: no OpenMP abort
    _FORKED.clear()
    exact = exact_truncated_balls(v, f, sources, r)
    exact_rows = 0
    for i, ((c1, d1), (c2, d2)) in enumerate(zip(here, there, strict=True)):
        assert np.array_equal(c1, c2) and np.array_equal(d1, d2)
        same = np.array_equal(c1, rows_of(*exact, i)[0]) and np.array_equal(d1, rows_of(*exact, i)[1])
        assert same or name == "dgpc"  # (a row of a bump top without saddles stays with DGPC)
        exact_rows += same
    assert exact_rows > len(sources) // 2


def test_nearly_flat_grid_with_tiny_saddles_is_covered_along_its_diagonal():
    """The corner (-1, -1) of the paper's F5 = exp(-81/16 (u^2 + v^2)) at Table 1's mesh 4.

    Its saddles have excesses of 6e-11 - 1e-10 rad, and the straight geodesics along the grid
    diagonal run exactly through them, in the sliver between the windows of their two sides.
    With saddles only above 1e-9 rad (the first margin) 14 diagonal vertices went unreached and
    others were up to 4 h long; F5's Table 1 cell at mesh 4 came out 0.5645 instead of 0.4068.
    """
    import pygeodesic.geodesic as pg

    step = 6.0 / 960
    v, f = grid(51, -1.0 - 25 * step, -1.0 + 25 * step)
    v[:, 2] = np.exp(-81.0 / 16.0 * (v[:, 0] ** 2 + v[:, 1] ** 2))
    s = 25 * 51 + 25
    ref = pg.PyGeodesicAlgorithmExact(v, f.astype(np.int32)).geodesicDistances(np.array([s], np.int32), None)[0]
    assert_exact_balls(v, f, np.array([s]), 0.1, [ref], 1e-9 * mean_edge(v, f))
