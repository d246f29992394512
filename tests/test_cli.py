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
