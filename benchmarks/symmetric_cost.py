"""What the symmetric variant costs in pointwise accuracy, on the paper's surfaces.

    python benchmarks/symmetric_cost.py [--levels 1 2]

For Table 1 (regular meshes, 121 points, preset "regular") and Table 2 (unstructured meshes,
vertices of mesh 1 in [-1, 1]^2, preset "unstructured"), scale=1.0, prints the paper's metric
max | |Lx|/2 - |H| | of the plain operator (eq. (14)) and of the symmetric variant
(t_xp = sqrt(t_x t_p), union of the balls), both built over every row.
"""

from __future__ import annotations

import argparse

import torch

from torch_lbo import LocalizedLBO
from torch_lbo.experiments import (
    SURFACES,
    TABLE_PRESETS,
    evaluation_rows,
    graph_vertices,
    max_curvature_error,
    paper_mesh,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    print("| table | mesh | surface | eq. (14) | symmetric | ratio |")
    print("|---|---|---|---|---|---|")
    for table in (1, 2):
        for level in args.levels:
            uv, faces = paper_mesh(table, level)
            rows = evaluation_rows(table, uv, "mesh1")
            for name, surface in SURFACES.items():
                v = graph_vertices(surface, uv)
                errs = []
                for symmetric in (False, True):
                    op = LocalizedLBO(
                        v, faces, preset=TABLE_PRESETS[table], scale=1.0, symmetric=symmetric, progress=False
                    )
                    hn = op(torch.from_numpy(v)).numpy()[rows] / 2
                    errs.append(max_curvature_error(hn, surface, uv[rows]))
                print(
                    f"| {table} | {level} | {name} | {errs[0]:.6g} | {errs[1]:.6g} | {errs[1] / errs[0]:.3f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
