"""The remeshing benchmark (issue #16) runs end to end in quick mode and returns sane figures."""

import importlib.util
import math
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "remeshing.py"


def load():
    spec = importlib.util.spec_from_file_location("remeshing", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_remeshing_quick(tmp_path):
    bench = load()
    res = bench.main(["--quick", "--out", str(tmp_path / "r.json"), "--plot", str(tmp_path / "r.png")])
    assert (tmp_path / "r.json").exists() and (tmp_path / "r.png").exists()
    assert res["operators"] == list(bench.OPERATORS)
    assert set(res["vertices"]) == set(bench.MESHINGS)
    for name in bench.OPERATORS:
        assert res["build_s_per_mesh"][name] >= 0
    chance = 1 / len(bench.CLASSES)
    for task in ("cls", "reg"):
        for name in bench.OPERATORS:
            s = res["tasks"][task][name]
            assert set(s) == {"train", *bench.MESHINGS, "epoch_s"}
            for key, stat in s.items():
                ok = math.isfinite(stat["mean"]) and math.isfinite(stat["std"]) and stat["std"] >= 0
                assert ok, f"{task} {name} {key}"
            if task == "cls":
                assert s["train"]["mean"] > chance, name  # fitted the training meshing
                assert all(0 <= s[m]["mean"] <= 1 for m in bench.MESHINGS)
            else:
                assert all(s[m]["mean"] > 0 for m in bench.MESHINGS)
    # an operator's H feature beats no operator at all on the training meshing
    reg = res["tasks"]["reg"]
    assert min(reg[n]["train"]["mean"] for n in bench.OPERATORS if n != "none") < reg["none"]["train"]["mean"]
