"""Convergence of the mean curvature on icospheres, per preset, backend and unit convention.

    python benchmarks/sphere_convergence.py [--max-subdivisions 6] [--samples 150]

Prints, for icospheres of radius 2 refined 642 -> 40,962 vertices, the max relative error of
|H| against 1/R over the 12 valence-5 vertices and a random sample of rows (the same rows
for every configuration). The figures in
docs/operator.md and docs/geodesics.md come from this script.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

from torch_lbo import mean_curvature

CONFIGS = [
    ("unstructured", "exact", "auto"),
    ("unstructured", "exact", 1.0),
    ("regular", "exact", "auto"),
    ("regular", "exact", 1.0),
    ("unstructured", "euclidean", "auto"),
    ("unstructured", "heat", "auto"),
]


def sample_rows(mesh: trimesh.Trimesh, samples: int) -> np.ndarray:
    """The 12 valence-5 vertices (where a lattice-fitted preset is worst) plus a random sample."""
    valence = np.bincount(mesh.edges_unique.ravel(), minlength=len(mesh.vertices))
    irregular = np.flatnonzero(valence != 6)
    rest = np.random.default_rng(0).choice(len(mesh.vertices), min(samples, len(mesh.vertices)), replace=False)
    return np.union1d(irregular, rest)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-subdivisions", type=int, default=6)
    ap.add_argument("--samples", type=int, default=150)
    ap.add_argument("--radius", type=float, default=2.0)
    args = ap.parse_args()
    levels = list(range(3, args.max_subdivisions + 1))
    meshes = [trimesh.creation.icosphere(subdivisions=s, radius=args.radius) for s in levels]
    header = "| preset | geodesic | scale | " + " | ".join(f"{len(m.vertices):,} V" for m in meshes) + " |"
    print(header)
    print("|" + "---|" * (3 + len(meshes)))
    for preset, geodesic, scale in CONFIGS:
        cells = []
        for m in meshes:
            rows = sample_rows(m, args.samples)
            t0 = time.perf_counter()
            h = mean_curvature(
                m.vertices, m.faces, method="eq14", preset=preset, geodesic=geodesic, scale=scale, rows=rows
            )
            err = np.abs(h.numpy() * args.radius - 1).max()
            cells.append(f"{err:.2%} ({time.perf_counter() - t0:.0f} s)")
        print(f"| {preset} | {geodesic} | {scale} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
