"""Table-1 metric of each geodesic backend on one of the paper's surfaces, under refinement.

    python benchmarks/backend_convergence.py [--surface F1] [--levels 4] [--preset regular]

Regular meshes of [-3, 3]^2 with spacing 0.1 / 2^k, the paper's units (scale=1.0), the 121
evaluation points of Table 1, metric max | |Lx|/2 - |H| |. Only the 121 rows are built.
"""

from __future__ import annotations

import argparse
import time

from torch_lbo import mean_curvature_normal
from torch_lbo.experiments import (
    SURFACES,
    TABLE1_INTERVALS,
    graph_vertices,
    grid_points,
    max_curvature_error,
    regular_grid,
    table1_points,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--surface", default="F1", choices=sorted(SURFACES))
    ap.add_argument("--levels", type=int, default=4)
    ap.add_argument("--preset", default="regular")
    ap.add_argument("--backends", nargs="+", default=["exact", "heat", "euclidean"])
    args = ap.parse_args()
    surface = SURFACES[args.surface]
    print("| backend | " + " | ".join(f"mesh {k + 1}" for k in range(args.levels)) + " |")
    print("|" + "---|" * (1 + args.levels))
    for backend in args.backends:
        cells = []
        for k in range(args.levels):
            uv, faces = regular_grid(TABLE1_INTERVALS[k])
            rows = grid_points(uv, table1_points())
            t0 = time.perf_counter()
            hn = mean_curvature_normal(
                graph_vertices(surface, uv),
                faces,
                method="eq14",
                preset=args.preset,
                scale=1.0,
                geodesic=backend,
                rows=rows,
            )
            err = max_curvature_error(hn.numpy(), surface, uv[rows])
            cells.append(f"{err:.6f} ({time.perf_counter() - t0:.0f} s)")
        print(f"| {backend} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
