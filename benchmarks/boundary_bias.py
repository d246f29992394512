"""How the boundary biases eq. (14): error against the distance to the boundary.

    python benchmarks/boundary_bias.py [--intervals 80] [--preset unstructured]

A flat square [-1, 1]^2 (three-directional mesh), where Delta u = 0 and Delta (u^2 + v^2) = 4
exactly. For rows binned by their distance to the boundary in units of sqrt(t), prints the max
|L u| and max |L (u^2 + v^2) - 4|, and whether the rows are flagged by ``op.reaches_boundary``.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch

from torch_lbo import LocalizedLBO
from torch_lbo.experiments import regular_grid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--intervals", type=int, default=80)
    ap.add_argument("--preset", default="unstructured")
    args = ap.parse_args()
    uv, faces = regular_grid(args.intervals, -1.0, 1.0)
    v = np.column_stack([uv, np.zeros(len(uv))])
    op = LocalizedLBO(v, faces, method="eq14", preset=args.preset, scale=1.0)
    lin = op(torch.from_numpy(uv[:, 0].copy())).numpy()
    quad = op(torch.from_numpy((uv**2).sum(1))).numpy() - 4.0
    dist = 1.0 - np.abs(uv).max(axis=1)
    s = dist / np.sqrt(op.t.numpy())
    flagged = op.reaches_boundary.numpy()
    print(
        f"{args.intervals} intervals, preset {args.preset!r}, median sqrt(t) = {np.median(np.sqrt(op.t.numpy())):.4f}"
    )
    print("| distance / sqrt(t) | rows | flagged | max abs L u | max abs L(u^2+v^2) - 4 |")
    print("|---|---|---|---|---|")
    edges = [0, 0.5, 1, 2, 3, 4, 6, 8, 10, np.inf]
    for lo, hi in itertools.pairwise(edges):
        m = (s >= lo) & (s < hi)
        if m.any():
            print(
                f"| [{lo:g}, {hi:g}) | {m.sum()} | {flagged[m].mean():.0%} | {np.abs(lin[m]).max():.3g} | {np.abs(quad[m]).max():.3g} |"
            )


if __name__ == "__main__":
    main()
