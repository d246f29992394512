"""The learning examples run in quick mode and report what they claim."""

import importlib.util
from pathlib import Path

import torch

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_train_shapes_quick(capsys):
    acc = load("train_shapes").main(["--quick"])
    assert acc > 0.6  # chance is 1/3
    assert "test accuracy" in capsys.readouterr().out


def test_bunny_hks_quick(tmp_path):
    sig = load("bunny_hks").main(["--quick", "--out", str(tmp_path / "hks.png")])
    assert sig.shape == (1241, 4) and torch.isfinite(sig).all() and (sig > 0).all()
    assert (tmp_path / "hks.png").exists()


def test_smoothing_fit_quick(tmp_path):
    results = load("smoothing_fit").main(["--quick", "--out", str(tmp_path / "fit.png")])
    assert min(results.values()) < 0.7 * results[0.0]
    assert (tmp_path / "fit.png").exists()


def test_cache_timing_quick(capsys):
    speedup = load("cache_timing").main(["--quick"])
    assert speedup > 1.0  # a load is cheaper than a build
    assert "cache hit" in capsys.readouterr().out


def test_every_user_example_accepts_quick():
    """Examples are what users copy: each one has a --quick mode (measurement scripts live in benchmarks/)."""
    for path in sorted(EXAMPLES.glob("*.py")):
        assert "--quick" in path.read_text(), f"{path.name} has no --quick mode"


def test_pictures_are_written_by_default_into_the_temp_folder(tmp_path, monkeypatch, capsys):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    load("smoothing_fit").main(["--quick"])
    assert (tmp_path / "smoothing_fit.png").exists()
    assert f"picture: {tmp_path / 'smoothing_fit.png'}" in capsys.readouterr().out
