"""Error maps in the style of the paper's Figs. 5-6: | |Lx|/2 - |H| | over [-1, 1]^2.

    python benchmarks/error_maps.py [--surfaces F3 F6] [--level 2] [--out docs/reproduction]

For each surface, one PNG per table (regular mesh of Table 1, unstructured mesh of Table 2) at
the given level, with the operator of each table's preset (scale=1.0, exact geodesics), every
vertex in [-1, 1]^2 evaluated.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.tri
import numpy as np
import torch

from torch_lbo.experiments import SURFACES, TABLE_PRESETS, graph_vertices, paper_mesh
from torch_lbo.module import LocalizedLBO


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--surfaces", nargs="+", default=["F3", "F6"], choices=sorted(SURFACES))
    ap.add_argument("--level", type=int, default=2)
    ap.add_argument("--out", default="docs/reproduction")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.surfaces:
        surface = SURFACES[name]
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        for ax, table in zip(axes, (1, 2), strict=False):
            uv, faces = paper_mesh(table, args.level)
            rows = np.flatnonzero((np.abs(uv) <= 1 + 1e-12).all(1))
            v = graph_vertices(surface, uv)
            op = LocalizedLBO(v, faces, method="eq14", preset=TABLE_PRESETS[table], scale=1.0, rows=rows, progress=True)
            hn = op(torch.from_numpy(v)).numpy() / 2
            err = np.abs(np.linalg.norm(hn, axis=1) - surface.abs_mean_curvature(uv[rows, 0], uv[rows, 1]))
            full = np.full(len(uv), np.nan)
            full[rows] = err
            inside = faces[np.isfinite(full[faces]).all(1)]  # the mesh's own triangles in [-1, 1]^2
            tri = matplotlib.tri.Triangulation(uv[:, 0], uv[:, 1], inside)
            sc = ax.tripcolor(tri, np.nan_to_num(full), shading="gouraud", cmap="viridis")
            ax.set_aspect("equal")
            ax.set_xlim(-1, 1)
            ax.set_ylim(-1, 1)
            kind = "regular" if table == 1 else "unstructured"
            ax.set_title(f"{name}, {kind} mesh {args.level}: max {err.max():.3g}", fontsize=9)
            fig.colorbar(sc, ax=ax, shrink=0.8)
        fig.suptitle(f"| |Lx|/2 - |H| | of eq. (14) on {name} = {surface.formula}", fontsize=10)
        path = out / f"error_map_{name}.png"
        fig.savefig(path, dpi=100, bbox_inches="tight")
        plt.close(fig)
        print(path)


if __name__ == "__main__":
    main()
