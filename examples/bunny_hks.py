"""Heat kernel signatures of the scanned bunny (tests/data/bunny_small.ply).

    python examples/bunny_hks.py [--quick] [--k 60] [--out bunny_hks.png]

The mesh's high-order (P2) eigenbasis, its first k eigenpairs at the vertices, HKS at 4
log-spaced times; prints the eigenvalues and the HKS range, and writes a picture when matplotlib
is installed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torch_lbo import load_mesh
from torch_lbo.plotting import picture_path, pyplot
from torch_lbo.spectral import eigs, hks

BUNNY = Path(__file__).resolve().parent.parent / "tests" / "data" / "bunny_small.ply"


def main(argv: list[str] | None = None) -> torch.Tensor:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--k", type=int, default=60)
    ap.add_argument("--out", default=None, help="picture (default: bunny_hks.png in the temp folder; '' for none)")
    args = ap.parse_args(argv)
    k = 20 if args.quick else args.k
    v, f = load_mesh(BUNNY)
    basis = eigs(v, f, k=k)  # the high-order (P2) basis at the vertices
    times = torch.logspace(-1.5, 0.5, 4, dtype=torch.float64) / basis.evals[1]
    sig = hks(basis.evals, basis.evecs, times)  # (V, 4)
    print(f"bunny: {len(v)} vertices, first eigenvalues {[round(x, 3) for x in basis.evals[:6].tolist()]}")
    print(f"HKS at t = {[f'{t:.3g}' for t in times.tolist()]}: range {sig.min().item():.3g} .. {sig.max().item():.3g}")
    out = picture_path(args.out, "bunny_hks.png")
    if out is not None:
        plt = pyplot()
        if plt is None:
            return sig
        fig = plt.figure(figsize=(12, 3.2))
        for j in range(4):
            ax = fig.add_subplot(1, 4, j + 1, projection="3d")
            ax.scatter(v[:, 0], v[:, 2], v[:, 1], c=sig[:, j].log().numpy(), s=3, cmap="magma")
            ax.set_title(f"log HKS, t = {times[j]:.3g}", fontsize=8)
            ax.set_axis_off()
        fig.savefig(out, dpi=100, bbox_inches="tight")
        print(f"picture: {out}")
    return sig


if __name__ == "__main__":
    main()
