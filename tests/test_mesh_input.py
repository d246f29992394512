"""Issue #14: what a new user hits first (textures without pillow, degenerate and seam-merged
meshes, unreferenced OBJ lines, PLY strips, unpacking eigs, half-precision input, mesh objects)."""

import sys

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import load_mesh
from torch_lbo.mesh.checks import check_manifold_edges, check_mesh, check_orientation, mesh_arrays


def obj_text(verts, faces, *, textured=True):
    """OBJ lines: mtllib/usemtl naming a missing material and texture, a vt per face corner."""
    lines = ["mtllib missing.mtl"] if textured else []
    lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in verts]
    if textured:
        lines += ["usemtl textured_material"]
    for k, (a, b, c) in enumerate(faces):
        if textured:
            lines += [f"vt {0.1 * (k % 7):.3f} {0.1 * (k % 5):.3f}"] * 3
            lines.append(f"f {a + 1}/{3 * k + 1} {b + 1}/{3 * k + 2} {c + 1}/{3 * k + 3}")
        else:
            lines.append(f"f {a + 1} {b + 1} {c + 1}")
    return "\n".join(lines) + "\n"


def off_text(verts, faces):
    rows = "".join(f"{x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in np.asarray(verts, float))
    return f"OFF\n{len(verts)} {len(faces)} 0\n" + rows + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces)


def assert_builds(loaded, oriented=True):
    v, f = check_mesh(loaded.vertices, loaded.faces)
    check_manifold_edges(f)
    if oriented:
        check_orientation(f)


# 1 ------------------------------------------------------------------------------------------


def test_textured_obj_loads_without_pillow(tmp_path, monkeypatch):
    for name in [k for k in sys.modules if k == "PIL" or k.startswith("PIL.")] + ["PIL", "PIL.Image"]:
        monkeypatch.setitem(sys.modules, name, None)  # `import PIL` now raises ImportError
    with pytest.raises(ImportError):
        import PIL  # noqa: F401
    m = trimesh.creation.icosphere(subdivisions=1)
    path = tmp_path / "textured.obj"
    path.write_text(obj_text(m.vertices, m.faces))
    loaded = load_mesh(path)
    assert loaded.vertices.shape == (42, 3)
    assert loaded.faces.shape == (80, 3)
    np.testing.assert_array_equal(loaded.vertices.numpy(), m.vertices)
    np.testing.assert_array_equal(loaded.faces.numpy(), m.faces)
    assert_builds(loaded)


def test_obj_polygons_negative_indices_and_comments(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text(
        "o quad\nv 0 0 0\nv 1 0 0 # a comment\nv 1 1 0\nv 0 1 0\ns off\nf -4/1/1 -3/2/1 -2/3/1 -1/4/1\nl 1 2\n"
    )
    loaded = load_mesh(path)
    assert loaded.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert loaded.report["triangulated_polygons"] == 1
    (tmp_path / "zero.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")
    with pytest.raises(ValueError, match="start at 1"):
        load_mesh(tmp_path / "zero.obj")


# 2 ------------------------------------------------------------------------------------------


def grid(n=4):
    """An n x n vertex grid in the plane z = 0, consistently wound (+z normals)."""
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    v = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(n * n)])
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            f += [[a, b, c], [a, c, d]]
    return v, np.array(f)


def test_zero_area_faces_are_dropped_and_the_result_builds(tmp_path):
    from torch_lbo import LocalizedLBO

    v, f = grid(4)
    # four collinear triangles along the border rows/columns, all on existing vertices
    collinear = np.array([[0, 4, 8], [3, 7, 11], [0, 1, 2], [12, 13, 14]])
    path = tmp_path / "collinear.off"
    path.write_text(off_text(v, np.concatenate([f, collinear])))
    loaded = load_mesh(path)
    assert loaded.report["degenerate_faces"] == 4
    assert loaded.faces.shape == (len(f), 3)
    assert_builds(loaded)
    op = LocalizedLBO(loaded.vertices, loaded.faces, geodesic="euclidean", method="eq14")
    assert op.shape == (16, 16)


def test_a_file_of_only_degenerate_faces_is_refused(tmp_path):
    path = tmp_path / "line.off"
    path.write_text(off_text([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]]))
    with pytest.raises(ValueError, match="degenerate"):
        load_mesh(path)


# 3 ------------------------------------------------------------------------------------------


def strip(direction, flip=False):
    """A quad strip from the segment (0,0,0)-(1,0,0) out along `direction`, its own 4 vertices."""
    d = np.asarray(direction, float)
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0] + d, [0, 0, 0] + d], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return v, (f[:, ::-1] if flip else f)


def soup(*parts):
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def test_merge_that_would_make_a_fin_is_undone(tmp_path):
    dirs = [(0, np.cos(a), np.sin(a)) for a in (0.0, 2 * np.pi / 3, 4 * np.pi / 3)]
    v, f = soup(*(strip(d) for d in dirs))
    path = tmp_path / "fin.off"
    path.write_text(off_text(v, f))
    loaded = load_mesh(path)
    assert_builds(loaded, oriented=False)
    assert loaded.report["unmerged_vertices"] == 6
    assert loaded.vertices.shape == (12, 3)


def test_merge_of_two_sheets_along_a_seam_still_happens(tmp_path):
    v, f = soup(strip((0, 1, 0)), strip((0, -1, 0), flip=True))
    path = tmp_path / "two.off"
    path.write_text(off_text(v, f))
    loaded = load_mesh(path)
    assert loaded.vertices.shape == (6, 3)
    assert loaded.report["merged_vertices"] == 2
    assert "unmerged_vertices" not in loaded.report
    assert_builds(loaded)


def test_merge_that_would_flip_a_winding_is_undone(tmp_path):
    v, f = soup(strip((0, 1, 0)), strip((0, -1, 0)))  # each sheet wound consistently, opposite to the other
    path = tmp_path / "flipped.off"
    path.write_text(off_text(v, f))
    loaded = load_mesh(path)
    assert_builds(loaded)
    assert loaded.report["unmerged_vertices"] == 4


def test_merge_that_would_make_a_bowtie_is_split(tmp_path):
    t1 = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2]]))
    t2 = (np.array([[0, 0, 0], [-1, 0, 0], [0, -1, 0]], float), np.array([[0, 1, 2]]))
    path = tmp_path / "bowtie.off"
    path.write_text(off_text(*soup(t1, t2)))
    loaded = load_mesh(path)
    assert loaded.vertices.shape == (6, 3)
    assert loaded.report["unmerged_vertices"] == 2
    assert_builds(loaded)


def test_closed_mesh_with_seam_copies_merges_into_a_closed_manifold(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.array(m.vertices), np.array(m.faces)
    # faces on one side get their own copies of their vertices, like a UV seam around the x = 0 cut
    east = v[f].mean(1)[:, 0] > 0
    copy_of = {}
    verts = list(map(tuple, v))
    for k in np.flatnonzero(east):
        for j in range(3):
            a = f[k, j]
            if a not in copy_of:
                copy_of[a] = len(verts)
                verts.append(tuple(v[a]))
            f[k, j] = copy_of[a]
    path = tmp_path / "seamed.obj"
    path.write_text(obj_text(np.array(verts), f))
    loaded = load_mesh(path)
    assert loaded.vertices.shape == (162, 3)
    assert loaded.faces.shape == (320, 3)
    assert "unmerged_vertices" not in loaded.report
    assert_builds(loaded)
    tm = trimesh.Trimesh(loaded.vertices.numpy(), loaded.faces.numpy(), process=False)
    assert tm.is_watertight
    assert tm.is_winding_consistent


# 4 ------------------------------------------------------------------------------------------


def test_vertex_map_counts_the_files_vertex_lines(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=1)
    v, f = np.array(m.vertices), np.array(m.faces)
    junk = np.array([[9, 9, 9], [8, 8, 8], [7, 7, 7]], float)
    at = 10  # unreferenced lines between the 10th and 11th vertex lines
    file_v = np.concatenate([v[:at], junk, v[at:]])
    file_f = np.where(f >= at, f + len(junk), f)
    path = tmp_path / "junk.obj"
    path.write_text(obj_text(file_v, file_f, textured=False))
    loaded = load_mesh(path)
    assert loaded.report["loaded_vertices"] == len(file_v)
    assert loaded.report["unreferenced_vertices"] == 3
    vm = loaded.vertex_map.numpy()
    assert vm.shape == (len(file_v),)
    assert (vm[at : at + 3] == -1).all()
    alive = vm >= 0
    np.testing.assert_array_equal(loaded.vertices.numpy()[vm[alive]], file_v[alive])
    np.testing.assert_array_equal(loaded.source_index.numpy(), np.flatnonzero(alive))
    np.testing.assert_array_equal(loaded.faces.numpy(), vm[file_f])


# 5 ------------------------------------------------------------------------------------------

PLY_HEADER = """ply
format ascii 1.0
comment triangle strips with -1 restarts
element vertex {n}
property float x
property float y
property float z
element tristrips 1
property list int int vertex_indices
end_header
"""


def test_ply_triangle_strips(tmp_path):
    # two rows of a 2 x 5 grid: vertex (i, r) at index 2 i + r; a strip zig-zags along the row
    n = 5
    row0 = [(i, r, 0.0) for i in range(n) for r in (0, 1)]
    row1 = [(i, r + 1, 0.0) for i in range(n) for r in (0, 1)]
    verts = row0 + row1
    s0 = list(range(2 * n)) + [2 * n - 1]  # a trailing repeated index: degenerate triangles, skipped
    s1 = list(range(2 * n, 4 * n))
    body = "".join(f"{x} {y} {z}\n" for x, y, z in verts)
    body += f"{len(s0) + 1 + len(s1)} " + " ".join(map(str, s0 + [-1] + s1)) + "\n"
    path = tmp_path / "strips.ply"
    path.write_text(PLY_HEADER.format(n=len(verts)) + body)
    loaded = load_mesh(path)
    assert loaded.report["strip_triangles"] == 2 * (2 * n - 2)
    # the rows share the line y = 1 through merged copies
    assert loaded.vertices.shape == (3 * n, 3)
    assert loaded.faces.shape == (4 * (n - 1), 3)
    assert_builds(loaded)
    v, f = loaded.vertices.numpy(), loaded.faces.numpy()
    normal_z = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    assert (np.sign(normal_z) == np.sign(normal_z[0])).all()  # alternating winding decoded


# 6 ------------------------------------------------------------------------------------------


def test_eigs_unpacks_and_keeps_its_attributes():
    from torch_lbo.baselines import CotanLaplacian
    from torch_lbo.spectral import Eigenbasis, eigs

    m = trimesh.creation.icosphere(subdivisions=2)
    basis = eigs(CotanLaplacian(m.vertices, m.faces), 4)
    evals, evecs = eigs(CotanLaplacian(m.vertices, m.faces), 4)
    assert isinstance(basis, Eigenbasis)
    assert torch.equal(evals, basis.evals)
    assert torch.equal(evecs, basis.evecs)
    assert evals.shape == (4,)
    assert evecs.shape == (162, 4)
    assert basis.mass.shape == (162,)
    assert basis.raw_evals.shape == (4,)
    assert basis[0] is basis.evals
    f32 = basis.to(torch.float32)
    assert isinstance(f32, Eigenbasis)
    assert f32.evecs.dtype == torch.float32
    assert f32.mass.dtype == torch.float32


# 7 ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda v: torch.tensor(v, dtype=torch.float16),
        lambda v: torch.tensor(v, dtype=torch.bfloat16),
        lambda v: np.asarray(v, dtype=np.float16),
    ],
)
def test_half_precision_vertices_warn_and_become_float64(make):
    m = trimesh.creation.icosphere(subdivisions=1)
    with pytest.warns(UserWarning, match="built in float64.*rounded to half precision"):
        v, _ = check_mesh(make(m.vertices), m.faces)
    assert v.dtype == np.float64
    np.testing.assert_allclose(v, m.vertices, atol=1e-2)


def test_single_and_double_precision_do_not_warn():
    import warnings

    m = trimesh.creation.icosphere(subdivisions=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_mesh(torch.tensor(m.vertices, dtype=torch.float32), m.faces)
        check_mesh(m.vertices, m.faces)


# 8 ------------------------------------------------------------------------------------------


def test_mesh_arrays(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=1)
    v, f = mesh_arrays(m)
    assert v is m.vertices
    assert f is m.faces
    assert mesh_arrays(m.vertices, m.faces) == (m.vertices, m.faces)
    path = tmp_path / "s.obj"
    m.export(path)
    loaded = load_mesh(path)
    v, f = mesh_arrays(loaded)
    assert v is loaded.vertices
    check_mesh(*mesh_arrays(m))
    with pytest.raises(TypeError, match=r"pass faces=\.\.\. or a mesh with \.vertices/\.faces"):
        mesh_arrays(m.vertices)
