"""Tests of the GMLS Laplace-Beltrami operator of torch_lbo.fit.rows (fast: small meshes only)."""

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from numpy.testing import assert_allclose
from scipy.spatial import Delaunay

from torch_lbo.experiments import jittered_icosphere
from torch_lbo.fit.rows import fit_operator, surface_neighbours
from torch_lbo.mesh.geometry import boundary_vertices, monomial_exponents


def _matrix(vertices, faces, **kw):
    indptr, indices, values, level = fit_operator(vertices, faces, **kw)
    n = vertices.shape[0]
    rows = kw.get("rows")
    r = n if rows is None else len(rows)
    return sp.csr_matrix((values, indices, indptr), shape=(r, n)), level, (indptr, indices, values)


def _plane(n=18, seed=0):
    """Jittered Delaunay grid on [0, 1]^2 in the plane z = 0 (boundary vertices kept on the square)."""
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 1.0, n)
    xy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    inner = ((xy > 0) & (xy < 1)).all(1)
    xy[inner] += rng.uniform(-0.3, 0.3, (inner.sum(), 2)) / (n - 1)
    faces = Delaunay(xy).simplices.astype(np.int64)
    return np.column_stack([xy, np.zeros(len(xy))]), faces


def _mean_curvature(lap, v):
    """H = |Lx| / 2, positive where Lx points inward (against x, as on a sphere)."""
    lx = lap @ v
    return -np.sign((lx * v).sum(1)) * np.linalg.norm(lx, axis=1) / 2


def _laplacian_of_monomial(x, y, a, b):
    exact = np.zeros_like(x)
    if a >= 2:
        exact += a * (a - 1) * x ** (a - 2) * y**b
    if b >= 2:
        exact += b * (b - 1) * x**a * y ** (b - 2)
    return exact


@pytest.mark.parametrize("order", [2, 3, 4])
def test_plane_exact_on_monomials_interior_and_boundary(order):
    v, f = _plane()
    lap, level, _ = _matrix(v, f, order=order)
    bnd = boundary_vertices(f)
    assert bnd.size > 0
    on_b = np.zeros(len(v), dtype=bool)
    on_b[bnd] = True
    # one-sided boundary stencils get the next even order (the interior's symmetric cancellation is lost)
    assert (level[~on_b] == order).all()
    assert (level[on_b] == min(order + 2 - order % 2, 6)).all()
    x, y = v[:, 0] - 0.4, v[:, 1] - 0.55
    size = abs(lap) @ np.ones(len(v))  # round-off scale of a row applied to values of size 1
    for a, b in monomial_exponents(order):
        err = np.abs(lap @ (x**a * y**b) - _laplacian_of_monomial(x, y, a, b))
        assert (err / size).max() <= 1e-11, (a, b, err.max(), err[bnd].max())
    # the boundary rows of order 4 are exact up to degree 6, the interior ones are not
    if order == 4:
        for a, b in monomial_exponents(6)[15:]:
            err = np.abs(lap @ (x**a * y**b) - _laplacian_of_monomial(x, y, a, b))
            assert (err / size)[bnd].max() <= 1e-11, (a, b, err[bnd].max())
        assert np.abs(lap @ x**6 - 30 * x**4)[~on_b].max() > 1e-6


def test_boundary_rows_converge_like_the_interior_on_a_cap():
    # cap of the unit sphere (polar angle < 65 deg): with order 4 on the one-sided boundary rows
    # the boundary error is ~4x the interior's and grows with refinement (h^3 against h^4)
    from torch_lbo.mesh.geometry import boundary_vertices as bv

    v, f = jittered_icosphere(5)
    inside = v[:, 2] > np.cos(np.radians(65.0))
    f = f[inside[f].all(1)]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(used.size)
    v, f = v[used], remap[f]
    on_b = np.zeros(len(v), dtype=bool)
    on_b[bv(f)] = True
    lap, level, (indptr, _, _) = _matrix(v, f)
    err = np.abs(_mean_curvature(lap, v) - 1.0)
    assert err[on_b].max() <= 1.0 * err[~on_b].max(), (err[on_b].max(), err[~on_b].max())
    assert err.max() < 2e-5
    counts = np.diff(indptr)
    assert counts.max() <= 2 * counts.mean()
    four, _, _ = _matrix(v, f, boundary_order=4)
    err4 = np.abs(_mean_curvature(four, v) - 1.0)
    assert err4[on_b].max() > 2 * err4[~on_b].max()


def test_plane_not_exact_beyond_order():
    v, f = _plane()
    lap, _, _ = _matrix(v, f, order=2)
    x = v[:, 0] - 0.4
    assert np.abs(lap @ x**4 - 12 * x**2).max() > 1e-6


def test_row_sums_zero_and_sorted_rows():
    v, f = jittered_icosphere(3)
    lap, _, (indptr, indices, values) = _matrix(v, f)
    assert indptr.dtype == np.int64
    assert indices.dtype == np.int32
    assert values.dtype == np.float64
    scale = np.abs(values).max()
    assert np.abs(lap @ np.ones(v.shape[0])).max() <= 1e-13 * scale * 48
    for r in range(0, v.shape[0], 97):
        row = indices[indptr[r] : indptr[r + 1]]
        assert (np.diff(row) > 0).all()
        assert r in row
    counts = np.diff(indptr)
    assert counts.mean() <= 48
    assert counts.max() <= 2 * counts.mean()


def test_sphere_mean_curvature_fourth_order():
    # order 4 reaches ~2e-4 at 2,562 jittered vertices; an order-2 fit, a fit without the metric
    # (Christoffel) term or a wrong frame is off by 1e-3 or more
    v, f = jittered_icosphere(4)
    lap, level, _ = _matrix(v, f)
    assert (level == 4).all()
    err = np.abs(_mean_curvature(lap, v) - 1.0)
    assert err.max() < 4e-4
    lap2, _, _ = _matrix(v, f, order=2)
    err2 = np.abs(_mean_curvature(lap2, v) - 1.0)
    assert err2.max() > 4 * err.max()


def test_sphere_radius_scaling_and_rows_subset():
    v, f = jittered_icosphere(3)
    rows = np.array([5, 0, 17, 300])
    lap, _, _ = _matrix(3.0 * v, f, rows=rows)
    full, _, _ = _matrix(3.0 * v, f)
    np.testing.assert_allclose(lap.toarray(), full[rows].toarray(), rtol=0, atol=1e-12)
    h = np.linalg.norm(lap @ (3.0 * v), axis=1) / 2
    np.testing.assert_allclose(h, 1 / 3.0, rtol=5e-3)


def test_two_close_sheets_never_coupled():
    # two parallel sheets two edge lengths apart (disjoint), and a thin closed box (one surface)
    v, f = _plane(14)
    h = 1.0 / 13
    v2 = np.concatenate([v, v + [0, 0, 2 * h]])
    f2 = np.concatenate([f, f[:, ::-1] + len(v)])
    lap, _, _ = _matrix(v2, f2)
    coo = lap.tocoo()
    assert not ((coo.row < len(v)) != (coo.col < len(v))).any()
    box = trimesh.creation.box(extents=[1.0, 1.0, 0.1])
    bv, bf = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=0.05)
    m = trimesh.Trimesh(bv, bf, process=True)
    bv, bf = np.asarray(m.vertices), np.asarray(m.faces)
    lap, _, _ = _matrix(bv, bf)
    coo = lap.tocoo()
    top, bottom = bv[:, 2] > 0.049, bv[:, 2] < -0.049
    assert not (top[coo.row] & bottom[coo.col]).any()
    st = surface_neighbours(bv, bf, None, 32)
    c = st.tocoo()
    assert not (top[c.row] & bottom[c.col]).any()


def _hostile_meshes():
    out = {}
    box = trimesh.creation.box(extents=[1, 1, 1])
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=0.2)
    m = trimesh.Trimesh(v, f, process=True)
    out["box"] = (np.asarray(m.vertices), np.asarray(m.faces))
    m = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=12)
    out["cylinder"] = (np.asarray(m.vertices), np.asarray(m.faces))
    m = trimesh.creation.icosphere(subdivisions=1)
    out["ico1"] = (np.asarray(m.vertices), np.asarray(m.faces))
    m = trimesh.creation.torus(1.0, 0.1, major_sections=24, minor_sections=5)
    out["thin_torus"] = (np.asarray(m.vertices), np.asarray(m.faces))
    rng = np.random.default_rng(1)
    p = rng.standard_normal((600, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    from scipy.spatial import ConvexHull

    out["random"] = (p, ConvexHull(p).simplices.astype(np.int64))
    m = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(m.vertices).copy()
    f = np.asarray(m.faces)
    e = f[rng.choice(len(f), 20, replace=False)][:, :2]
    v[e[:, 0]] = v[e[:, 1]] + 1e-7 * rng.standard_normal((20, 3))
    out["needles"] = (v, f)
    return out


@pytest.mark.parametrize("name", ["box", "cylinder", "ico1", "thin_torus", "random", "needles"])
def test_hostile_meshes_finite(name):
    v, f = _hostile_meshes()[name]
    lap, level, (_, _, values) = _matrix(v, f)
    assert np.isfinite(values).all()
    assert set(np.unique(level)) <= {4, 2, 0, -1}
    assert np.abs(lap @ np.ones(len(v))).max() <= 1e-10 * np.abs(values).max()
    assert np.isfinite(lap @ v).all()


def test_deterministic():
    v, f = jittered_icosphere(3, seed=4)
    a = fit_operator(v, f)
    b = fit_operator(v, f)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_surface_neighbours_basic():
    v, f = jittered_icosphere(2)
    st = surface_neighbours(v, f, np.array([0, 3]), 12)
    assert st.shape == (2, len(v))
    assert (np.diff(st.indptr) == 12).all()
    assert st[0, 0] == 0
    assert 0 in st.indices[: st.indptr[1]]
    d = np.linalg.norm(v - v[3], axis=1)
    # the 12 selected of row 3 are (through the surface) among its nearest
    assert st.data[st.indptr[1] :].max() <= np.sort(d)[20]


def _reference_stencil(graph, x, k, target, max_rings, min_normal_dot):
    """One row by the definition: rings over the edge graph until ``target`` vertices are reached,
    then the k nearest admissible ones by float32 squared distance, ties by index (slow)."""
    adj = graph.adjacency
    reached, ring, prev = [x], [x], -1
    for _ in range(max_rings):
        nxt = [w for u in ring for w in adj.indices[adj.indptr[u] : adj.indptr[u + 1]] if w not in reached]
        nxt = list(dict.fromkeys(nxt))
        reached += nxt
        ring = nxt
        if len(reached) >= target or len(reached) == prev:
            break
        prev = len(reached)
    pos, nrm = graph.pos32, graph.nrm32
    keyed = []
    for w in reached:
        if w == x:
            keyed.append((np.float32(-1.0), w))
        elif float(np.dot(nrm[w], nrm[x])) > np.float32(min_normal_dot):
            d = pos[w] - pos[x]
            keyed.append((np.float32(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]), w))
    return sorted(w for _, w in sorted(keyed)[:k])


def test_stencil_kernel_matches_the_definition():
    """The compiled top-k search against sorting every reached vertex, on a jittered sphere and
    on two close sheets of opposing normals (rows must not take the other sheet's vertices)."""
    from torch_lbo.neighbourhoods.surface import SurfaceGraph, stencil_arrays

    v, f = jittered_icosphere(2)
    top = v.copy()
    top[:, 2] = np.abs(top[:, 2])  # a closed lens: two sheets meeting at the rim
    for verts in (v, top):
        graph = SurfaceGraph(verts, f)
        rows = np.arange(len(verts))
        for k, mnd in ((12, 0.0), (28, 0.5), (60, -2.0)):
            cols, dist = stencil_arrays(graph, rows, k, mnd)
            for x in rows[::7]:
                want = _reference_stencil(graph, int(x), k, int(np.ceil(1.5 * k)), 64, mnd)
                got = cols[x][cols[x] < len(verts)].tolist()
                assert got == want, (k, mnd, int(x))
                assert_allclose(dist[x][: len(got)], np.linalg.norm(verts[got] - verts[x], axis=1), rtol=1e-15)


def test_bad_inputs_raise():
    v, f = _plane(6)
    with pytest.raises(ValueError, match="vertices"):
        fit_operator(v[:, :2], f)
    with pytest.raises(ValueError, match="faces"):
        fit_operator(v, f + len(v))
    with pytest.raises(TypeError, match="faces"):
        fit_operator(v, f.astype(float))
    with pytest.raises(ValueError, match="order"):
        fit_operator(v, f, order=7)
    with pytest.raises(ValueError, match="neighbours"):
        fit_operator(v, f, neighbours=10)
    with pytest.raises(ValueError, match="rows"):
        fit_operator(v, f, rows=np.array([len(v)]))
    with pytest.raises(ValueError, match="support"):
        fit_operator(v, f, support=1.0)
    with pytest.raises(ValueError, match="weight_power"):
        fit_operator(v, f, weight_power=0)
    with pytest.raises(ValueError, match="resolved"):
        fit_operator(v, f, resolved=2.0)
    with pytest.raises(ValueError, match="boundary_order must be >= order"):
        fit_operator(v, f, order=4, boundary_order=2)
    with pytest.raises(ValueError, match="retry_neighbours"):
        fit_operator(v, f, retry_neighbours=5)
    bad = v.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        fit_operator(bad, f)
    with pytest.raises(ValueError, match="k must"):
        surface_neighbours(v, f, None, 1)


def test_order_choice_keeps_order4_where_h_vanishes_on_a_curved_surface():
    # the paper's F4 at Table 1 level 3: |H| ~ 0.0035 at (0.4, +-0.4) on a curved surface; a
    # consistency test relative to |H| rejected order 4 there (error 0.018 with order 2)
    from torch_lbo.experiments import SURFACES, evaluation_rows, graph_vertices, paper_mesh

    surf = SURFACES["F4"]
    uv, f = paper_mesh(1, 3)
    rows = evaluation_rows(1, uv)
    v = graph_vertices(surf, uv)
    lap, level, _ = _matrix(v, f, rows=rows)
    assert (level == 4).all()
    err = np.abs(np.linalg.norm(lap @ v, axis=1) / 2 - surf.abs_mean_curvature(uv[rows, 0], uv[rows, 1]))
    assert err.max() < 0.003, err.max()


def _graph_subdivided(times=2, seed=0):
    """A random Delaunay graph patch refined 1-to-4 ``times`` times, every vertex on the surface."""
    xy = np.random.default_rng(seed).uniform(0, 1, (150, 2))
    v = np.column_stack([xy, np.zeros(len(xy))])
    f = Delaunay(xy).simplices
    for _ in range(times):
        v, f = trimesh.remesh.subdivide(v, f)
    v[:, 2] = 0.3 * np.sin(2 * v[:, 0]) * np.cos(v[:, 1])
    return np.asarray(v), np.asarray(f)


def test_unstable_stencils_are_retried_on_more_neighbours():
    # refined 1-to-4 meshes put some one-sided stencils on a few lines: their fit is unstable
    # (without the curvature scale, which would also refit the rows the first fit gave up on)
    v, f = _graph_subdivided()
    _, lev0, _ = _matrix(v, f, retry_neighbours=0, curvature_scale=0.0)
    lap, lev, (indptr, _, _) = _matrix(v, f, curvature_scale=0.0)
    asked = np.where(np.isin(np.arange(len(v)), boundary_vertices(f)), 6, 4)
    assert (lev0 < asked).sum() > (lev < asked).sum()
    retried = np.diff(indptr) > 48
    assert retried.any()
    assert np.diff(indptr).max() <= 2 * 28
    assert np.abs(lap @ np.ones(len(v))).max() < 1e-9 * np.abs(lap).max()


def test_unresolved_rows_are_not_fitted_to_their_kinks():
    # chord midpoints make the refined mesh the old polyhedron: order 4 resolves its kinks and
    # its H at the old vertices moves by ~100%; the resolution test hands those rows to order 2
    # on their stencil (curvature_scale=0: 0.036) or, by default, to the curvature scale
    # (fit_scale: 0.137; eq. (14) with Euclidean distances moves by 0.206 here)
    def onto(p):
        return p / np.sqrt(((p / np.array([1.0, 0.8, 0.6])) ** 2).sum(1))[:, None]

    base = trimesh.creation.icosphere(3)
    v0 = onto(np.asarray(base.vertices))
    f0 = np.asarray(base.faces)
    vc, fc = trimesh.remesh.subdivide(v0, f0)
    vs = np.asarray(vc).copy()
    vs[len(v0) :] = onto(vs[len(v0) :])
    _, lev_s, _ = _matrix(vs, fc)
    assert (lev_s == 4).all()  # on the smooth surface every row keeps order 4
    n0 = np.asarray(trimesh.Trimesh(v0, f0, process=False).vertex_normals)

    def h(lap, v):
        return ((lap @ v)[: len(v0)] * n0).sum(1) / 2

    spreads = {}
    for key, kw in {"no test": {"resolved": 0.0}, "stencil": {"curvature_scale": 0.0}, "default": {}}.items():
        lap0, _, _ = _matrix(v0, f0, **kw)
        lapc, lev_c, _ = _matrix(np.asarray(vc), fc, **kw)
        h0 = h(lap0, v0)
        spreads[key] = np.median(np.abs(h(lapc, np.asarray(vc)) - h0)) / np.median(np.abs(h0))
        if key == "stencil":
            assert (lev_c == 2).mean() > 0.9
    assert spreads["no test"] > 0.5 and spreads["stencil"] < 0.06 and spreads["default"] < 0.18, spreads


def test_the_resolution_test_leaves_stencils_wider_than_the_curvature_radius_alone():
    # icosphere 1 (42 vertices): a 28-point stencil covers most of the sphere; order 2 there is
    # worse than order 4 (|H - 1| 0.47 against 0.24)
    m = trimesh.creation.icosphere(1)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    lap, level, _ = _matrix(v, f)
    assert (level == 4).all()
    assert np.abs(_mean_curvature(lap, v) - 1.0).max() < 0.3
