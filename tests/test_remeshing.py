"""The remeshing benchmark (issue #16) runs end to end in quick mode and writes sane figures.

The benchmark runs as a script, the way a user runs it; tests never import from benchmarks/.
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks" / "remeshing.py"
# what a default run of benchmarks/remeshing.py covers (its OPERATORS and MESHINGS)
OPERATORS = ["none", "cotan", "robust", "eq14", "default"]
MESHINGS = {"regular", "jittered", "random", "anisotropic"}


@pytest.mark.slow  # ~10 s alone, 30 s under load: a small training run
def test_remeshing_quick(tmp_path):
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, str(BENCH), "--quick", "--out", str(out), "--plot", str(png)]
    subprocess.run(cmd, cwd=ROOT, env=env, check=True)  # output shows on failure
    assert out.exists() and png.exists()
    res = json.loads(out.read_text())
    assert res["operators"] == OPERATORS
    assert set(res["vertices"]) == MESHINGS
    for name in OPERATORS:
        assert res["build_s_per_mesh"][name] >= 0
    # every class has config["per_class"] shapes, split into train and test
    n_classes = (res["n_train"] + res["n_test"]) / res["config"]["per_class"]
    chance = 1 / n_classes
    for task in ("cls", "reg"):
        for name in OPERATORS:
            s = res["tasks"][task][name]
            assert set(s) == {"train", *MESHINGS, "epoch_s"}
            for key, stat in s.items():
                ok = math.isfinite(stat["mean"]) and math.isfinite(stat["std"]) and stat["std"] >= 0
                assert ok, f"{task} {name} {key}"
            if task == "cls":
                assert s["train"]["mean"] > chance, name  # fitted the training meshing
                assert all(0 <= s[m]["mean"] <= 1 for m in MESHINGS)
            else:
                assert all(s[m]["mean"] > 0 for m in MESHINGS)
    # an operator's H feature beats no operator at all on the training meshing
    reg = res["tasks"]["reg"]
    assert min(reg[n]["train"]["mean"] for n in OPERATORS if n != "none") < reg["none"]["train"]["mean"]
