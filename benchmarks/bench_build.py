"""Build time of the operators against the cotangent builds users compare with, same run.

    python benchmarks/bench_build.py [--mesh icosphere|noisy-icosphere|torus] [--sizes 10000 100000]
        [--configs exact-regular exact-default heat-regular ...] [--sample-rows 2000]
        [--max-seconds 900]

Meshes: an icosphere of radius 1 (the subdivision level whose vertex count is closest to each
size: 10,242 / 40,962 / 163,842 / 655,362) or a torus lattice (R = 1, r = 0.4, n x n vertices
with n = round(sqrt(size))); ``noisy-icosphere``: the icosphere with Gaussian noise of 5% of its
mean edge length on every coordinate (seed 0), where every row of the default operator fails the
resolution test and is fitted at its curvature scale (docs/local-fit.md). For each mesh: robust-laplacian's `mesh_laplacian` and libigl's
`cotmatrix` (the baselines), one potpourri3d heat-method solve per vertex (timed on 20 sources
and extrapolated), and our builds (every row, all cores). For the exact and Euclidean backends,
whose cost is per row, two builds of ``--sample-rows`` and 3x as many random rows (``rows=``)
give the fixed cost and the cost per row; a configuration whose estimate exceeds
``--max-seconds`` is reported as that estimate, marked "(estimated)", instead of being built.
Heat builds are always run: their cost is per colour, not per row; so are the default operator's
(``fit-default``, the local fit, ``fit-plain``, the same without the coarse rows' referee, and
``fit-order2``). Ratios are
against robust-laplacian measured in the same run, and for the heat backend also against one
potpourri3d solve per vertex.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

from torch_lbo import LocalizedLBO
from torch_lbo.experiments import lattice_torus

CONFIGS = {
    "exact-regular": {"geodesic": "exact", "preset": "regular"},
    "exact-default": {"geodesic": "exact"},
    "exact-quartic": {"geodesic": "exact", "method": "eq14-quartic"},
    "heat-regular": {"geodesic": "heat", "preset": "regular"},
    "heat-default": {"geodesic": "heat"},
    "euclidean-regular": {"geodesic": "euclidean", "preset": "regular"},
    "euclidean-default": {"geodesic": "euclidean"},
    # the default operator (local fit, no kernel option given), without its coarse rows' referee,
    # and its order-2 variant
    "fit-default": {},
    "fit-plain": {"referee": False},
    "fit-order2": {"order": 2},
}


def make_mesh(kind: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    if kind == "torus":
        n = round(float(np.sqrt(size)))
        return lattice_torus(n, n)
    sub = min(range(10), key=lambda k: abs(10 * 4**k + 2 - size))
    m = trimesh.creation.icosphere(subdivisions=sub)
    v = np.asarray(m.vertices)
    if kind == "noisy-icosphere":
        sigma = 0.05 * float(np.asarray(m.edges_unique_length).mean())
        v = v + np.random.default_rng(0).normal(scale=sigma, size=v.shape)
    return v, np.asarray(m.faces)


def timed(fn, *args, **kwargs) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", choices=["icosphere", "noisy-icosphere", "torus"], default="icosphere")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000])
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--sample-rows", type=int, default=1000)
    ap.add_argument("--max-seconds", type=float, default=900.0)
    ap.add_argument("--no-per-vertex-heat", action="store_true", help="skip timing one heat solve per vertex")
    ap.add_argument("--no-compadre", action="store_true", help="skip pycompadre (needs the `baselines` extra)")
    args = ap.parse_args()
    import igl
    import potpourri3d as pp3d
    import robust_laplacian

    # load the compiled kernels (numba's disk cache, ~1 s once per process) outside the timings
    tv, tf = lattice_torus(12, 12)
    LocalizedLBO(tv, tf, progress=False)
    print("| vertices | method | build | / robust-laplacian | vs. one heat solve per vertex | nonzeros |")
    print("|---|---|---|---|---|---|")
    for size in args.sizes:
        v, f = make_mesh(args.mesh, size)
        n = len(v)
        out = []
        base, _ = timed(robust_laplacian.mesh_laplacian, v, f)
        out.append(("robust-laplacian mesh_laplacian", base, "-"))
        out.append(("igl.cotmatrix", timed(igl.cotmatrix, v, f)[0], "-"))
        if not args.no_compadre:
            # the accuracy anchor of the default operator (optional: the `baselines` extra)
            from bench_local_fit import compadre

            anchor = compadre(v, f)
            if anchor is not None:
                out.append(("pycompadre GMLS order 4 (apply to xyz included)", anchor[1], f"~{anchor[2] * n:,.0f}"))
        per_vertex = float("nan")
        if not args.no_per_vertex_heat:
            solver = pp3d.MeshHeatMethodDistanceSolver(v, f)
            sources = np.linspace(0, n - 1, 20).astype(int)
            t0 = time.perf_counter()
            for s in sources:
                solver.compute_distance(int(s))
            per_vertex = (time.perf_counter() - t0) / len(sources) * n
            del solver
            out.append(("potpourri3d, one heat solve per vertex (extrapolated)", per_vertex, "-"))
        rng = np.random.default_rng(0)
        for name in args.configs:
            kw = CONFIGS[name]
            per_row_cost = kw.get("geodesic", "heat") != "heat"  # fit and heat builds are always run
            if per_row_cost and 3 * args.sample_rows < n:
                small, large = (
                    np.sort(rng.choice(n, k, replace=False)) for k in (args.sample_rows, 3 * args.sample_rows)
                )
                t_small = timed(LocalizedLBO, v, f, rows=small, progress=False, **kw)[0]
                t_large, part = timed(LocalizedLBO, v, f, rows=large, progress=False, **kw)
                per_row = max(t_large - t_small, 0.0) / (len(large) - len(small))
                estimate = t_large + per_row * (n - len(large))
                if estimate > args.max_seconds:
                    nnz = f"~{part.nnz * n / len(large):,.0f}"
                    out.append((f"{name} (estimated: {per_row * 1e3:.2f} ms per row)", estimate, nnz))
                    continue
            secs, op = timed(LocalizedLBO, v, f, progress=False, **kw)
            out.append((name, secs, f"{op.nnz:,}"))
            del op
        for name, secs, nnz in out:
            known = name.startswith("heat") and not np.isnan(per_vertex)
            vs_heat = f"{per_vertex / secs:.0f}x faster" if known else "-"
            print(f"| {n:,} | {name} | {secs:.2f} s | {secs / base:.1f}x | {vs_heat} | {nnz} |", flush=True)


if __name__ == "__main__":
    main()
