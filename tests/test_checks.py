"""Every input check: a clear error naming the argument, what was given, and the fix."""

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, mean_curvature


def build(v, f, **kw):
    return LocalizedLBO(v, f, **{"method": "eq14", **kw})  # eq. (14), whose checks these are


@pytest.fixture
def mesh(small_sphere):
    v, f = small_sphere
    return v.copy(), f.copy()


def test_transposed_faces(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match=r"`faces` should have shape \(F,3\), got \(3, 320\).*faces.T"):
        build(v, f.T)


def test_transposed_vertices(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match=r"`vertices` should have shape \(V,3\), got \(3, 162\).*vertices.T"):
        build(v.T, f)


def test_quads(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match="quads"):
        build(v, np.column_stack([f, f[:, 0]]))


def test_float_faces(mesh):
    v, f = mesh
    with pytest.raises(TypeError, match=r"`faces` must be an integer.*float64.*astype"):
        build(v, f.astype(float))
    with pytest.raises(TypeError, match="`faces` must be an integer"):
        build(torch.as_tensor(v), torch.as_tensor(f).float())


def test_bad_vertex_dtype(mesh):
    v, f = mesh
    with pytest.raises(TypeError, match="`vertices` must hold real numbers"):
        build(v.astype(complex), f)
    with pytest.raises(TypeError, match="`vertices` must hold real numbers"):
        build(np.array([["a", "b", "c"]] * 4), f)


def test_out_of_range(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match=r"\[0, 161\].*got range \[1, 162\].*1-based"):
        build(v, f + 1)
    g = f.copy()
    g[3, 1] = -4
    with pytest.raises(ValueError, match=r"got range \[-4, 161\]"):
        build(v, g)


def test_nan_and_inf(mesh):
    v, f = mesh
    v[7, 2] = np.nan
    v[9, 0] = np.inf
    with pytest.raises(ValueError, match=r"NaN or inf in 2 row\(s\), first at index \[7, 9\]"):
        build(v, f)


def test_zero_area_and_repeated_indices(mesh):
    v, f = mesh
    g = f.copy()
    g[5] = [g[5, 0], g[5, 0], g[5, 1]]
    with pytest.raises(ValueError, match="repeat a vertex index.*face 5"):
        build(v, g)
    w = v.copy()
    a, b, c = f[11]
    w[c] = 0.5 * (w[a] + w[b])  # collinear
    with pytest.raises(ValueError, match="zero-area.*face 11"):
        build(w, f)


def test_unreferenced_vertices(mesh):
    v, f = mesh
    v2 = np.vstack([v, [[5.0, 5.0, 5.0]]])
    with pytest.raises(ValueError, match=r"1 vertex/vertices that no face references \(first: \[162\]\)"):
        build(v2, f)


def test_empty_and_tiny(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match="`faces` is empty"):
        build(v, np.zeros((0, 3), np.int64))
    with pytest.raises(ValueError, match="at least 3 vertices"):
        build(v[:2], f[:0])


@pytest.mark.parametrize(
    ("kw", "err", "pattern"),
    [
        ({"preset": "fast"}, ValueError, r"`preset` must be one of \('regular', 'unstructured'\), got 'fast'"),
        ({"geodesic": "dijkstra"}, ValueError, r"`geodesic` must be one of .*'dijkstra'"),
        ({"beta": 0.1}, ValueError, "`beta` and `gamma` go together"),
        ({"beta": -0.1, "gamma": 1.0}, ValueError, "`beta` must be positive"),
        ({"t": 0.01, "beta": 0.1, "gamma": 1.0}, ValueError, "either `t` or"),
        ({"t": -1.0}, ValueError, "`t` must be positive"),
        ({"t": np.ones(5)}, ValueError, r"`t` should be a scalar or have shape \(V,\) = \(162,\), got \(5,\)"),
        ({"r": np.nan}, ValueError, "`r` must be positive and finite"),
        ({"r": "big"}, TypeError, "`r` must be a positive number"),
        ({"eta": 2.0}, ValueError, "`eta` .* must be < 1"),
        ({"eta": 0.0}, ValueError, "`eta` must be positive"),
        ({"scale": "mm"}, ValueError, "`scale` must be 'auto' or a positive length, got 'mm'"),
        ({"scale": -1.0}, ValueError, "`scale` must be positive"),
        ({"rows": [0, 162]}, ValueError, r"`rows` indices must lie in \[0, 161\].*\[0, 162\]"),
        ({"rows": [0.5]}, TypeError, "`rows` must be integer"),
        ({"rows": []}, ValueError, "`rows` is empty"),
        ({"rows": [[0, 1]]}, ValueError, r"`rows` should have shape \(R,\)"),
        ({"dtype": torch.int64}, TypeError, "`dtype` must be a floating"),
    ],
)
def test_parameter_checks(mesh, kw, err, pattern):
    v, f = mesh
    with pytest.raises(err, match=pattern):
        build(v, f, **kw)


def test_forward_checks(small_sphere):
    v, f = small_sphere
    op = LocalizedLBO(v, f, rows=[0, 1], method="eq14")
    with pytest.raises(
        ValueError, match=r"`f` should have shape \(V,\), \(V,C\) or \(B,V,C\) with V=162, got \(161, 3\)"
    ):
        op(torch.zeros(161, 3))
    with pytest.raises(ValueError, match="got \\(1, 2, 162, 3\\)"):
        op(torch.zeros(1, 2, 162, 3))
    with pytest.raises(TypeError, match="floating point"):
        op(torch.zeros(162, dtype=torch.int64))
    with pytest.raises(TypeError, match="torch.Tensor"):
        op(np.zeros(162))


def test_operator_mismatch(small_sphere):
    v, f = small_sphere
    op = LocalizedLBO(v, f, rows=[0], method="eq14")
    with pytest.raises(ValueError, match="either `operator` or operator options"):
        mean_curvature(v, f, operator=op, method="eq14", preset="regular")


def test_duplicate_faces(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match=r"1 duplicate triangle\(s\).*unique"):
        build(v, np.vstack([f, f[4:5, [1, 2, 0]]]))


def test_non_manifold_edge_refused_for_exact_only():
    from torch_lbo.experiments import regular_grid

    uv, f = regular_grid(8, -1, 1)
    v = np.column_stack([uv, np.zeros(len(uv))])
    i = 40
    v2 = np.vstack([v, (v[i] + v[i + 1]) / 2 + [0, 0, 0.1]])
    f2 = np.vstack([f, [[i, i + 1, len(v)]]])  # a fin on an interior edge
    with pytest.raises(ValueError, match=r"non-manifold edge.*\[40, 41\].*'heat' or 'euclidean'"):
        build(v2, f2, geodesic="exact")  # eq. (14): the local fit needs no manifold edges
    for backend in ("heat", "euclidean"):
        op = build(v2, f2, geodesic=backend)
        assert torch.isfinite(op.matrix.values()).all()


def test_inconsistent_orientation(small_sphere):
    from torch_lbo import mean_curvature_normal

    v, f = small_sphere
    g = f.copy()
    g[::5] = g[::5][:, [0, 2, 1]]
    with pytest.raises(ValueError, match="not consistently oriented.*fix_winding"):
        mean_curvature(v, g)
    # the operator and the mean curvature normal do not depend on orientation
    assert torch.equal(build(v, g).matrix.to_dense(), build(v, f).matrix.to_dense())
    assert torch.allclose(mean_curvature_normal(v, g, method="eq14"), mean_curvature_normal(v, f, method="eq14"))


def test_describe_mesh_counts_what_it_sees():
    from torch_lbo.mesh.report import describe_mesh

    # two triangles joined at vertex 0 only (a bowtie), plus an unreferenced vertex and a repeated index
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [3, 3, 3.0]])
    f = np.array([[0, 1, 2], [0, 3, 4], [1, 1, 2]])
    r = describe_mesh(v, f)
    assert r.non_manifold_vertices.tolist() == [0] and r.components == 1
    assert r.repeated_index_faces.tolist() == [2] and r.unreferenced_vertices.tolist() == [5]
    assert len(r.non_manifold_edges) == 0 and r.consistently_oriented
    # a closed sphere: no boundary, one component; two spheres: two components
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=1)
    two = describe_mesh(np.vstack([m.vertices, m.vertices + 3]), np.vstack([m.faces, m.faces + len(m.vertices)]))
    assert (two.components, two.boundary_loops, two.boundary_edges) == (2, 0, 0)
    # a sphere with two faces removed far apart: two boundary loops of 3 edges each
    faces = np.delete(m.faces, [0, int(np.argmin(m.vertices[m.faces[:, 0], 2]))], axis=0)
    holes = describe_mesh(m.vertices, faces)
    assert (holes.boundary_loops, holes.boundary_edges) == (2, 6)


def test_edge_uses_matches_a_loop_over_faces():
    # every undirected edge, ascending, with its number of triangles: against a dict filled face by
    # face, on random (also degenerate and non-manifold) faces and on a closed and an open mesh
    from torch_lbo.mesh.geometry import boundary_vertices, edge_uses

    rng = np.random.default_rng(0)
    cases = [rng.integers(0, n, size=(m, 3)) for n, m in ((4, 3), (12, 40), (40, 300), (200, 150))]
    sphere = trimesh.creation.icosphere(subdivisions=2)
    cases += [np.asarray(sphere.faces), np.asarray(sphere.faces)[:200]]
    for faces in cases:
        count = {}
        for tri in faces.tolist():
            for i, j in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
                key = (min(i, j), max(i, j))
                count[key] = count.get(key, 0) + 1
        keys = sorted(count)
        edges, uses = edge_uses(faces)
        assert edges.dtype == np.int64 and uses.dtype == np.int64
        np.testing.assert_array_equal(edges, np.array(keys, dtype=np.int64).reshape(-1, 2))
        np.testing.assert_array_equal(uses, [count[k] for k in keys])
        rim = sorted({v for k in keys if count[k] == 1 for v in k})
        np.testing.assert_array_equal(boundary_vertices(faces), rim)
    assert len(boundary_vertices(np.asarray(sphere.faces))) == 0
