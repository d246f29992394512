"""First eigenvalues of -Delta on the unit sphere: ours against cotan and robust-laplacian.

    python benchmarks/sphere_spectrum.py [--subdivisions 3 4 5] [--k 50] [--plot docs/spectral_eigenfunctions.png]

Exact spectrum: l (l + 1) with multiplicity 2l + 1. Prints the max and mean relative error of
the first k nonzero eigenvalues for the symmetric localized operator (heat-corrected and raw),
the cotangent Laplacian with mixed Voronoi mass, and robust-laplacian's (Sharp & Crane 2020)
when installed (pip install 'torch-lbo[baselines]').
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.linalg import eigsh

from torch_lbo import LocalizedLBO
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.plotting import pyplot
from torch_lbo.spectral import eigs


def exact(k: int) -> np.ndarray:
    l = np.concatenate([[l] * (2 * l + 1) for l in range(40)])[: k + 1]
    return l * (l + 1.0)


def rel_errors(vals: np.ndarray, k: int) -> tuple[float, float]:
    e = np.abs(vals[1 : k + 1] - exact(k)[1:]) / exact(k)[1:]
    return float(e.max()), float(e.mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subdivisions", type=int, nargs="+", default=[3, 4, 5])
    ap.add_argument("--k", type=int, default=50)
    ap.add_argument("--plot", default="")
    args = ap.parse_args()
    print(f"| vertices | method | max rel. error (first {args.k}) | mean rel. error | time |")
    print("|---|---|---|---|---|")
    for sub in args.subdivisions:
        m = trimesh.creation.icosphere(subdivisions=sub)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        t0 = time.perf_counter()
        op = LocalizedLBO(v, f, method="eq14-symmetric", progress=False)
        b = eigs(op, args.k + 1)
        t_ours = time.perf_counter() - t0
        rows = [
            ("localized, symmetric, heat-corrected", b.evals.numpy(), t_ours),
            ("localized, symmetric, raw", b.raw_evals.numpy(), t_ours),
        ]
        t0 = time.perf_counter()
        c = eigs(CotanLaplacian(v, f), args.k + 1)
        rows.append(("cotan + mixed Voronoi mass", c.evals.numpy(), time.perf_counter() - t0))
        try:
            import robust_laplacian

            t0 = time.perf_counter()
            lap, mass = robust_laplacian.mesh_laplacian(v, f)
            vals = eigsh(lap, k=args.k + 1, M=sp.csc_matrix(mass), sigma=-1e-8, which="LM")[0]
            rows.append(("robust-laplacian", np.sort(vals), time.perf_counter() - t0))
        except ImportError:
            pass
        for name, vals, secs in rows:
            mx, mean = rel_errors(vals, args.k)
            print(f"| {len(v):,} | {name} | {mx:.3%} | {mean:.3%} | {secs:.1f} s |", flush=True)
        plt = pyplot() if args.plot and sub == args.subdivisions[-1] else None
        if plt is not None:
            fig = plt.figure(figsize=(12, 3.3))
            for j, idx in enumerate([1, 4, 9, 16]):
                ax = fig.add_subplot(1, 4, j + 1, projection="3d")
                ax.scatter(v[:, 0], v[:, 1], v[:, 2], c=b.evecs[:, idx].numpy(), s=2, cmap="coolwarm")
                ax.set_title(f"eigenfunction {idx}, lambda = {b.evals[idx]:.3f}", fontsize=8)
                ax.set_box_aspect((1, 1, 1))
                ax.set_axis_off()
            fig.savefig(args.plot, dpi=100, bbox_inches="tight")
            print(f"picture: {args.plot}")


if __name__ == "__main__":
    main()
