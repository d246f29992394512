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
    res = subprocess.run([sys.executable, "-m", "torch_lbo.cli", "demo", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--subdivisions" in res.stdout
