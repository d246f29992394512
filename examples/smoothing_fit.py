"""Denoise a texture on a surface with the Dirichlet-energy regularizer.

    python examples/smoothing_fit.py [--quick] [--out smoothing.png]

A smooth "texture" g = sin(3x) cos(2y) on a sphere plus Gaussian noise; minimise
||f - noisy||_M^2 + lam * dirichlet_energy(f) by Adam for several lam, and print the error
against the clean texture (the regularizer's effect). Writes a plot when matplotlib is installed.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import trimesh

from torch_lbo import LocalizedLBO
from torch_lbo.plotting import picture_path, pyplot
from torch_lbo.regularizers import dirichlet_energy


def main(argv: list[str] | None = None) -> dict[float, float]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None, help="picture (default: smoothing_fit.png in the temp folder; '' for none)")
    args = ap.parse_args(argv)
    m = trimesh.creation.icosphere(subdivisions=3 if args.quick else 4)
    v = np.asarray(m.vertices)
    op = LocalizedLBO(v, m.faces, progress=False, method="eq14")
    clean = torch.as_tensor(np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1]))
    noisy = clean + 0.3 * torch.randn(len(v), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    mass = op.mass
    steps = 150 if args.quick else 400
    results = {}
    for lam in (0.0, 1e-3, 1e-2, 1e-1):
        f = noisy.clone().requires_grad_(True)
        opt = torch.optim.Adam([f], lr=0.05)
        for _ in range(steps):
            opt.zero_grad()
            loss = (mass * (f - noisy) ** 2).sum() + lam * dirichlet_energy(f, op)
            loss.backward()
            opt.step()
        err = torch.sqrt((mass * (f.detach() - clean) ** 2).sum() / mass.sum()).item()
        results[lam] = err
        print(f"lambda = {lam:g}: RMS error against the clean texture {err:.4f}")
    out = picture_path(args.out, "smoothing_fit.png")
    if out is not None:
        plt = pyplot()
        if plt is None:
            return results
        fig, ax = plt.subplots(figsize=(4, 3))
        lams = [1e-4] + list(results)[1:]
        ax.semilogx(lams, list(results.values()), "o-")
        ax.set_xlabel("lambda (0 plotted at 1e-4)")
        ax.set_ylabel("RMS error vs clean")
        fig.savefig(out, dpi=100, bbox_inches="tight")
        print(f"picture: {out}")
    return results


if __name__ == "__main__":
    main()
