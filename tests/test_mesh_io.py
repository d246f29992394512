"""load_mesh: seams merged, soups glued, unreferenced vertices dropped, changes reported."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torch_lbo import LocalizedLBO, load_mesh, mean_curvature

DATA = Path(__file__).parent / "data"


def write_textured_obj(path, mesh, rng):
    """An OBJ whose every face corner has its own texture coordinate (a seam everywhere)."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in mesh.vertices]
    faces = []
    for k, (a, b, c) in enumerate(mesh.faces):
        lines += [f"vt {u:.6f} {w:.6f}" for u, w in rng.random((3, 2))]
        faces.append(f"f {a + 1}/{3 * k + 1} {b + 1}/{3 * k + 2} {c + 1}/{3 * k + 3}")
    path.write_text("\n".join(lines + faces) + "\n")


def test_textured_obj_is_not_a_soup(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=2)
    path = tmp_path / "textured.obj"
    write_textured_obj(path, m, np.random.default_rng(0))
    naive = trimesh.load(path, force="mesh", process=True)
    assert len(naive.vertices) == 3 * len(m.faces)  # what a naive load gives
    loaded = load_mesh(path)
    v, f = loaded
    assert v.shape == (len(m.vertices), 3) and v.dtype == torch.float64
    assert f.shape == (len(m.faces), 3) and f.dtype == torch.int64
    assert loaded.report["merged_vertices"] == 3 * len(m.faces) - len(m.vertices)
    # same surface: every face maps to a face of the original
    orig = {tuple(sorted(map(tuple, np.round(m.vertices[t], 9)))) for t in m.faces}
    got = {tuple(sorted(map(tuple, np.round(v.numpy()[t], 9)))) for t in f.numpy()}
    assert got == orig
    h = mean_curvature(v, f)
    assert torch.all((h - 1).abs() < 0.05)


@pytest.mark.parametrize("ext", ["obj", "ply", "off", "stl", "glb"])
def test_formats(tmp_path, ext):
    m = trimesh.creation.icosphere(subdivisions=2)
    path = tmp_path / f"sphere.{ext}"
    m.export(path)
    v, f = load_mesh(path)
    assert v.shape == (162, 3) and f.shape == (320, 3)
    np.testing.assert_allclose(np.sort(v.numpy(), axis=0), np.sort(m.vertices, axis=0), atol=1e-6)


def test_unreferenced_degenerate_and_duplicate_faces_with_map(tmp_path):
    path = tmp_path / "dirty.off"
    verts = [[0, 0, 0], [9, 9, 9], [1, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]]  # 1 unused, 5 = copy of 2
    faces = [[0, 2, 3], [2, 4, 3], [5, 4, 3], [0, 2, 5], [3, 0, 2]]  # face 2 dup of 1, face 3 degenerate, 4 dup of 0
    path.write_text(
        "OFF\n6 5 0\n"
        + "".join(f"{a} {b} {c}\n" for a, b, c in verts)
        + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces)
    )
    loaded = load_mesh(path)
    assert loaded.vertices.shape == (4, 3) and loaded.faces.shape == (2, 3)
    assert loaded.report == {
        "loaded_vertices": 6,
        "loaded_faces": 5,
        "merged_vertices": 1,
        "unreferenced_vertices": 1,
        "degenerate_faces": 1,
        "duplicate_faces": 2,
    }
    assert loaded.vertex_map.tolist() == [0, -1, 1, 2, 3, 1]
    assert loaded.source_index.tolist() == [0, 2, 3, 4]
    np.testing.assert_array_equal(loaded.vertices.numpy(), np.array(verts, float)[[0, 2, 3, 4]])


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="is not a file"):
        load_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "points.ply"
    bad.write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n"
    )
    with pytest.raises(ValueError, match="no triangles|could not read"):
        load_mesh(bad)


def test_scanned_bunny_against_cotan():
    """A real scan: finite curvature everywhere, and mostly the same signs and ranking as cotan.

    Cotan is no truth on a scan (it measures the scan's noise at the one-ring: on a sphere with noise
    of 0.2 edge its median error is 6); the default measures the noisiest rows at the surface's
    curvature scale (fit.scale), which moved its Spearman correlation with cotan from 0.745 to 0.681
    and with eq. (14) from 0.743 to 0.673 (2026-12-25; sign agreement 0.916 -> 0.884)."""
    from scipy.stats import spearmanr

    from torch_lbo.baselines import CotanLaplacian
    from torch_lbo.mesh.geometry import vertex_normals

    v, f = load_mesh(DATA / "bunny_small.ply")
    assert v.shape == (1241, 3)
    h = mean_curvature(v, f).numpy()
    assert np.all(np.isfinite(h))
    cot = CotanLaplacian(v, f)(v) / 2
    h_cot = -(cot.numpy() * vertex_normals(v.numpy(), f.numpy())).sum(1)
    rho = spearmanr(h, h_cot).statistic
    strong = np.abs(h_cot) > np.quantile(np.abs(h_cot), 0.5)
    sign_agreement = np.mean(np.sign(h[strong]) == np.sign(h_cot[strong]))
    assert rho > 0.65, rho
    assert sign_agreement > 0.85, sign_agreement
    assert np.median(h) > 0  # mostly convex with outward faces
    op = LocalizedLBO(v, f, method="eq14")
    assert op.shape == (1241, 1241)
