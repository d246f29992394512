import subprocess
import sys
from pathlib import Path

from torch_lbo.cli import main


def test_demo_runs_and_reports(tmp_path, capsys):
    out = tmp_path / "demo.png"
    assert main(["demo", "--subdivisions", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "relative error" in text and "build:" in text
    assert out.exists() and out.stat().st_size > 1000


def test_console_script_help():
    res = subprocess.run(
        [sys.executable, "-m", "torch_lbo.cli", "demo", "--help"], check=False, capture_output=True, text=True
    )
    assert res.returncode == 0 and "--subdivisions" in res.stdout


def test_paper_tables_level1(tmp_path, capsys):
    assert (
        main(["paper-tables", "--table", "1", "--levels", "1", "--methods", "ours", "cotan", "--out", str(tmp_path)])
        == 0
    )
    text = capsys.readouterr().out
    assert "0.106606 / 0.106606 (=)" in text  # F2, ours, mesh 1
    assert (tmp_path / "table1.md").exists() and (tmp_path / "table1_F3.png").exists()


def test_no_command_prints_the_help(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "demo" in out and "paper-tables" in out


def test_top_level_help_does_not_import_torch():
    code = "import sys; from torch_lbo.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\nprint('torch' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert res.stdout.strip().endswith("False"), res.stdout


def test_demo_shows_the_default_and_the_paper_operator(tmp_path, capsys):
    assert main(["demo", "--subdivisions", "2", "--geodesic", "euclidean", "--out", ""]) == 0
    text = capsys.readouterr().out
    assert "default (fit): " in text and "method='fit'" in text and "paper eq. (14): " in text
    assert main(["demo", "--subdivisions", "2", "--method", "eq14", "--geodesic", "euclidean", "--out", ""]) == 0
    assert "default" not in capsys.readouterr().out


def test_demo_options_have_help():
    res = subprocess.run(
        [sys.executable, "-m", "torch_lbo.cli", "demo", "--help"], check=True, capture_output=True, text=True
    )
    assert "exact H is 1/radius" in res.stdout and "--method" in res.stdout
    assert all(name in res.stdout for name in ("fit", "eq14", "eq14-symmetric", "eq14-quartic"))


def test_demo_warns_for_eq14_with_heat_geodesics(capsys):
    import pytest

    with pytest.warns(UserWarning, match="does not converge"):
        main(["demo", "--subdivisions", "2", "--method", "eq14", "--geodesic", "heat", "--out", ""])


# ----------------------------------------------------------------------------- the user's mesh


def _sphere_obj(tmp_path):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3)  # unit sphere, outward faces, 642 vertices
    path = tmp_path / "sphere.obj"
    m.export(path)
    return path, m


def test_curvature_of_a_unit_sphere_is_one_in_every_format(tmp_path, capsys):
    import numpy as np
    import trimesh

    path, m = _sphere_obj(tmp_path)
    assert main(["curvature", str(path), "--out", str(tmp_path / "h.npy")]) == 0
    h = np.load(tmp_path / "h.npy")
    assert h.shape == (len(m.vertices),) and np.abs(h - 1.0).max() < 1e-3  # +1: outward faces
    assert "wrote 642 vertices of the file" in capsys.readouterr().out
    # the inward sphere (faces flipped) has H = -1: the sign follows the winding
    flipped = tmp_path / "inward.obj"
    trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False).export(flipped)
    assert main(["curvature", str(flipped), "--out", str(tmp_path / "in.csv")]) == 0
    lines = (tmp_path / "in.csv").read_text().splitlines()
    assert lines[0] == "mean_curvature" and len(lines) == 643
    assert np.abs(np.array(lines[1:], dtype=float) + 1.0).max() < 1e-3
    assert main(["curvature", str(path), "--out", str(tmp_path / "h.ply"), "--method", "intrinsic-delaunay"]) == 0
    back = trimesh.load(tmp_path / "h.ply", process=False)
    values = np.ravel(back.metadata["_ply_raw"]["vertex"]["data"]["mean_curvature"])
    assert back.vertices.shape == (642, 3) and len(back.faces) == 1280
    np.testing.assert_allclose(back.vertices, m.vertices, atol=1e-15)
    assert np.abs(values - 1.0).max() < 0.05  # the compact operator: cotan-like, not pointwise consistent


def test_curvature_options_and_errors(tmp_path, capsys):
    import numpy as np

    path, _ = _sphere_obj(tmp_path)
    assert main(["curvature", str(path), "--out", str(tmp_path / "h2.npy"), "--order", "2"]) == 0
    h2 = np.load(tmp_path / "h2.npy")
    assert 1e-3 < np.abs(h2 - 1.0).max() < 2e-2  # order 2 is less accurate than the default 4
    assert "order=2" in capsys.readouterr().out
    assert main(["curvature", str(path), "--out", str(tmp_path / "h.txt")]) == 2
    assert "--out must end in .npy, .csv, .ply" in capsys.readouterr().err
    assert main(["curvature", str(tmp_path / "missing.obj"), "--out", str(tmp_path / "h.npy")]) == 1
    assert "is not a file" in capsys.readouterr().err
    assert (
        main(
            ["curvature", str(path), "--out", str(tmp_path / "h.npy"), "--method", "intrinsic-delaunay", "--order", "3"]
        )
        == 1
    )
    assert "`order` does not apply to method='intrinsic-delaunay'" in capsys.readouterr().err


def test_operator_is_saved_in_the_cache_format_and_described(tmp_path, capsys):
    import torch

    from torch_lbo import LocalizedLBO

    bunny = Path(__file__).parent / "data" / "bunny_small.ply"
    out = tmp_path / "op.pt"
    assert main(["operator", str(bunny), "--out", str(out)]) == 0
    text = capsys.readouterr()
    op = LocalizedLBO.load(out)
    assert op.shape == (1241, 1241) and op.method == "fit"
    assert f"nnz={op.nnz}" in text.out and "entries per row: mean" in text.out and "build " in text.out
    n_low = int((op.row_order < 4).sum())
    assert f"{n_low} rows fell back below degree 4" in text.out and n_low > 600
    assert "rows by degree reproduced (row_order): 2: " in text.out
    from torch_lbo.fit import fallback_summary

    why = fallback_summary(op)  # the loaded file has the reasons too
    assert why["reason"]["unresolved"] > 0 and why["curvature_scale"] > 0, why
    assert (
        f"rows by fallback reason (row_fallback): none: {why['reason']['none']}, " in text.out
        and f"unresolved: {why['reason']['unresolved']}" in text.out
        and f"; {why['curvature_scale']} refitted at the curvature scale" in text.out
    ), text.out
    assert "warning: method='fit'" in text.err and "pass order=2" in text.err  # the remedy
    x = torch.as_tensor(op.rows, dtype=torch.float64)
    assert torch.equal(op(x), LocalizedLBO.load(out)(x))


def _non_manifold_ply(tmp_path):
    import numpy as np
    import trimesh

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1.0]])
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])  # three triangles on the edge [0, 1]
    path = tmp_path / "fin.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    return path


def test_check_names_a_non_manifold_edge_and_exits_1(tmp_path, capsys):
    path = _non_manifold_ply(tmp_path)
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "non-manifold edges (3 or more triangles): 1 (first: edge [0, 1], 3 triangles)" in out
    # per method: the exact geodesics of eq. (14) refuse it, the fit and the compact operator accept it
    assert "eq14, eq14-symmetric, eq14-quadratic, eq14-quartic: refuse: `faces` has 1 non-manifold edge" in out
    assert "fit: accepts: warns: a row at the 2 vertices of non-manifold edges" in out
    assert "intrinsic-delaunay: accepts: joins every sheet" in out
    assert "torch-lbo curvature (signed H): refuses" in out and "exit status 1" in out


def test_check_on_the_shipped_bunny_and_an_open_cap(tmp_path, capsys):
    import trimesh

    bunny = Path(__file__).parent / "data" / "bunny_small.ply"
    assert main(["check", str(bunny)]) == 0
    out = capsys.readouterr().out
    assert "connected components: 1\n" in out and "boundary loops: 0 (0 boundary edges)" in out
    assert "orientation: consistent" in out and "exit status 0" in out
    m = trimesh.creation.icosphere(subdivisions=3)
    keep = (m.vertices[m.faces][:, :, 2] > 0.3).all(1)  # the icosphere cut by the plane z = 0.3
    cap = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    cap.remove_unreferenced_vertices()
    cap.export(tmp_path / "cap.obj")
    assert main(["check", str(tmp_path / "cap.obj")]) == 0
    out = capsys.readouterr().out
    assert "boundary loops: 1 (" in out and "connected components: 1\n" in out


def test_check_reports_what_load_mesh_drops_and_a_flipped_face(tmp_path, capsys):
    import numpy as np
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    v = np.vstack([m.vertices, [[5.0, 5.0, 5.0]]])  # an unreferenced vertex (162)
    f = m.faces.copy()
    f[3] = f[3, ::-1]  # one face wound the other way
    f = np.vstack([f, f[10:11]])  # a duplicate of face 10
    path = tmp_path / "messy.obj"
    path.write_text(
        "".join(f"v {a} {b} {c}\n" for a, b, c in v) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    )
    assert main(["check", str(path)]) == 0  # every builder takes the mesh load_mesh returns
    out = capsys.readouterr().out
    assert "duplicate faces: 1 (first: face 320)" in out and "unreferenced vertices: 1 (first: vertex 162)" in out
    assert "load_mesh: unreferenced vertices 1, duplicate faces 1" in out
    assert "orientation: inconsistent: 3" in out and "torch-lbo curvature (signed H): refuses" in out
    assert "the file's arrays passed directly (without load_mesh) are refused" in out


def test_mesh_commands_help_says_what_they_compute(tmp_path):
    for command, words in (
        ("curvature", "signed mean curvature"),
        ("operator", "saves it with op.save"),
        ("check", "Exit status 0 when every method accepts"),
    ):
        res = subprocess.run(
            [sys.executable, "-m", "torch_lbo.cli", command, "--help"], check=True, capture_output=True, text=True
        )
        assert words in res.stdout and f"example: torch-lbo {command} " in res.stdout


def test_check_runs_as_a_process_with_its_exit_status(tmp_path):
    path = _non_manifold_ply(tmp_path)
    res = subprocess.run([sys.executable, "-m", "torch_lbo.cli", "check", str(path)], capture_output=True, text=True)
    assert res.returncode == 1 and "non-manifold" in res.stdout and "[0, 1]" in res.stdout


def test_the_demo_says_compiled_only_when_numba_compiled(capsys):
    assert main(["demo", "--subdivisions", "1", "--no-compare", "--out", ""]) == 0
    capsys.readouterr()
    assert main(["demo", "--subdivisions", "1", "--no-compare", "--out", ""]) == 0  # the kernels are loaded now
    out = capsys.readouterr().out
    assert "compiled" not in out and "default (fit)" in out
