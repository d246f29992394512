"""Issue #23: how far a per-row choice of stencil could go: the per-row oracle.

    PYTHONPATH=. python benchmarks/coarse_oracle.py [--levels 3 4] [--out results.json]

On the cells of benchmarks/coarse.py (sphere, ellipsoid, torus x regular / jittered / random x
~640 and ~2,560 vertices), the per-vertex error of |H| (relative to max |H|) of the default
(order 4), order 6, and the intrinsic Delaunay row (``diffusion_operator``), and of the *oracle*
that takes at each vertex the smaller error of a set of them: the best any per-row selector
between those stencils can do (a bound, not a method: it knows the exact H). The pass rule is
issue #23's against the best of cotan, robust-laplacian and the intrinsic Delaunay operator.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

import torch_lbo
from torch_lbo.baselines import CotanLaplacian

sys.path.insert(0, str(Path(__file__).resolve().parent))
import coarse  # noqa: E402
import remeshing  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", type=int, nargs="+", default=[3, 4])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", message=".*fell back.*")
    stat = lambda e: (float(np.sqrt((e**2).mean())), float(e.max()))  # noqa: E731
    rows, passing = [], {}
    for sname, shape in coarse.SHAPES.items():
        for meshing in ("regular", "jittered", "random"):
            for level in args.levels:
                v, f = remeshing.mesh_shape(shape, meshing, level, np.random.default_rng(level))
                exact = remeshing.exact_mean_curvature(shape, v)
                e = {
                    "order4": coarse.row_errors(torch_lbo.LocalizedLBO(v, f, progress=False), v, exact),
                    "order6": coarse.row_errors(torch_lbo.LocalizedLBO(v, f, order=6, progress=False), v, exact),
                    "cotan": coarse.row_errors(CotanLaplacian(v, f), v, exact),
                    "robust": coarse.row_errors(remeshing.RobustLaplacian(v, f), v, exact),
                    "intrinsic": coarse.row_errors(torch_lbo.diffusion_operator(v, f), v, exact),
                }
                peers = [stat(e[k]) for k in ("cotan", "robust", "intrinsic")]
                best_rms, best_max = min(p[0] for p in peers), min(p[1] for p in peers)
                candidates = {
                    "order4": e["order4"],
                    "order6": e["order6"],
                    "oracle 4|6": np.minimum(e["order4"], e["order6"]),
                    "oracle 4|intrinsic": np.minimum(e["order4"], e["intrinsic"]),
                    "oracle 4|6|intrinsic": np.minimum(np.minimum(e["order4"], e["order6"]), e["intrinsic"]),
                }
                row = {"surface": sname, "meshing": meshing, "vertices": len(v), "ratios": {}}
                text = []
                for name, err in candidates.items():
                    r, m = stat(err)
                    ok = r <= 1.5 * best_rms and m <= 2 * best_max
                    passing[name] = passing.get(name, 0) + int(ok)
                    row["ratios"][name] = {"rms": r / best_rms, "max": m / best_max, "pass": ok}
                    text.append(f"{name} {r / best_rms:.2f}/{m / best_max:.2f}{'' if ok else ' FAIL'}")
                rows.append(row)
                print(f"{sname:9s} {meshing:8s} {len(v):5d}  " + "  ".join(text), flush=True)
    print("cells passing: " + ", ".join(f"{k} {n} of {len(rows)}" for k, n in passing.items()))
    if args.out:
        Path(args.out).write_text(json.dumps({"rows": rows, "passing": passing}, indent=1))
    return rows


if __name__ == "__main__":
    main()
