"""Build time of the operators against the cotangent builds users compare with, same run.

    python benchmarks/bench_build.py [--subdivisions 5 6] [--skip-eq14-above 50000]

Icospheres of radius 1 (subdivision 5: 10,242 vertices; 6: 40,962; 7: 163,842). For each:
robust-laplacian's `mesh_laplacian` and libigl's `cotmatrix` (baselines), one potpourri3d
heat-method solve per vertex (timed on 50 sources and extrapolated), and our builds (every row,
all cores): eq. (14) with each preset, the quartic-corrected operator. Ratios are against
robust-laplacian measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

from torch_lbo import LocalizedLBO


def timed(fn, *args, **kwargs) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return time.perf_counter() - t0, out


def heat_solves(solver, sources) -> None:
    for s in sources:
        solver.compute_distance(int(s))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subdivisions", type=int, nargs="+", default=[5])
    ap.add_argument("--skip-eq14-above", type=int, default=50_000, help="skip the default-preset build above this size")
    args = ap.parse_args()
    import igl
    import potpourri3d as pp3d
    import robust_laplacian

    print("| vertices | method | build | / robust-laplacian | nonzeros |")
    print("|---|---|---|---|---|")
    for sub in args.subdivisions:
        m = trimesh.creation.icosphere(subdivisions=sub)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        n = len(v)
        rows = []
        base, _ = timed(robust_laplacian.mesh_laplacian, v, f)
        rows.append(("robust-laplacian mesh_laplacian", base, "-"))
        rows.append(("igl.cotmatrix", timed(igl.cotmatrix, v, f)[0], "-"))
        solver = pp3d.MeshHeatMethodDistanceSolver(v, f)
        per = timed(heat_solves, solver, np.linspace(0, n - 1, 50).astype(int))[0] / 50
        rows.append(("potpourri3d, one heat solve per vertex (extrapolated)", per * n, "-"))
        configs = [("eq. (14), preset regular", {"preset": "regular"}),
                   ("eq. (14), preset unstructured (default)", {}),
                   ("quartic-corrected", {"correction": "quartic"})]
        for name, kw in configs:
            if not kw and n > args.skip_eq14_above:
                rows.append((name + " (skipped)", float("nan"), "-"))
                continue
            secs, op = timed(LocalizedLBO, v, f, progress=False, **kw)
            rows.append((name, secs, f"{op.nnz:,}"))
        for name, secs, nnz in rows:
            print(f"| {n:,} | {name} | {secs:.2f} s | {secs / base:.1f}x | {nnz} |", flush=True)


if __name__ == "__main__":
    main()
