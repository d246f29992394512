import subprocess
import sys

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
