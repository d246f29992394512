"""Sweep the correction's fallback thresholds on the paper's surfaces.

    python benchmarks/correction_sweep.py [1:1 1:2 1:3 2:1 ...]   (table:level pairs)

For each (table, level, surface), prints min(cotan, eq. (14)) and the quartic corrected
operator's error for several (L1 ratio, condition) fallback thresholds, with the fraction of
rows that fell back. Evaluated at Table 1's 121 points or at mesh 1's vertices of Table 2.
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from torch_lbo import LocalizedLBO, correction
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.experiments import SURFACES, TABLE_PRESETS, evaluation_rows, graph_vertices, paper_mesh

THRESHOLDS = [(3.0, 1e10), (2.0, 1e10), (1.5, 1e10), (3.0, 1e6), (1.5, 1e6)]


def error(op, v, surface, uv, rows) -> float:
    hn = op(torch.from_numpy(v)).numpy() / 2
    return float(np.abs(np.linalg.norm(hn, axis=1) - surface.abs_mean_curvature(uv[rows, 0], uv[rows, 1])).max())


def main() -> None:
    cases = [tuple(map(int, a.split(":"))) for a in sys.argv[1:]] or [(1, 1), (1, 2), (1, 3)]
    saved = correction._MAX_L1_RATIO, correction._MAX_CONDITION
    for table, level in cases:
        uv, faces = paper_mesh(table, level)
        rows = evaluation_rows(table, uv, "mesh1")
        for name in SURFACES if table == 1 else ["F1", "F2", "F4"]:
            surface = SURFACES[name]
            v = graph_vertices(surface, uv)
            preset = TABLE_PRESETS[table]
            best = min(
                error(CotanLaplacian(v, faces, rows=rows), v, surface, uv, rows),
                error(
                    LocalizedLBO(v, faces, method="eq14", preset=preset, scale=1.0, rows=rows, progress=False),
                    v,
                    surface,
                    uv,
                    rows,
                ),
            )
            cells = []
            for ratio, cond in THRESHOLDS:
                correction._MAX_L1_RATIO, correction._MAX_CONDITION = ratio, cond
                op = LocalizedLBO(v, faces, preset=preset, scale=1.0, rows=rows, method="eq14-quartic", progress=False)
                fell = (op.row_order < 4).float().mean().item()
                cells.append(f"{ratio}/{cond:g}: {error(op, v, surface, uv, rows):.3g} ({fell:.0%})")
            print(f"| {table} | {level} | {name} | {best:.3g} | " + " | ".join(cells) + " |", flush=True)
    correction._MAX_L1_RATIO, correction._MAX_CONDITION = saved


if __name__ == "__main__":
    main()
