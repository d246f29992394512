"""Eq. (14) against the moment-corrected operator on a full build: cost, balls, signs, stability.

    python benchmarks/beyond_stats.py [--subdivisions 5] [--jitter 0.3]

On a jittered icosphere of radius 1 (vertices moved by up to jitter x mean edge in each
coordinate, then projected back), every row built: build time, mean ball size, nonzeros, fraction
of negative off-diagonal weights, max relative error of H, and, on the 642-vertex sphere, the
largest real part of the operator's eigenvalues (> 0 means heat flow with it would blow up) and
the largest stable explicit Euler step for f <- f + tau L f.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
import torch
import trimesh

from torch_lbo import LocalizedLBO, mean_curvature
from torch_lbo.baselines import CotanLaplacian
from torch_lbo.mesh.geometry import vertex_normals


def jittered_sphere(sub: int, jitter: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=sub)
    v = np.asarray(m.vertices).copy()
    e = m.edges_unique_length.mean()
    v += np.random.default_rng(seed).uniform(-jitter * e, jitter * e, v.shape)
    return v / np.linalg.norm(v, axis=1, keepdims=True), np.asarray(m.faces)


def to_scipy(op: LocalizedLBO) -> sp.csr_matrix:
    m = op.matrix.coalesce()
    i = m.indices().numpy()
    return sp.csr_matrix((m.values().numpy(), (i[0], i[1])), shape=tuple(m.shape))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subdivisions", type=int, default=5)
    ap.add_argument("--jitter", type=float, default=0.3)
    args = ap.parse_args()
    v, f = jittered_sphere(args.subdivisions, args.jitter)
    print(f"jittered icosphere, {len(v):,} vertices, every row built")
    print("| operator | build | mean ball | nonzeros | negative off-diagonal | max rel. error of H |")
    print("|---|---|---|---|---|---|")
    for name, kw in [
        ("eq. (14)", {}),
        ("quadratic correction", {"method": "eq14-quadratic"}),
        ("quartic correction", {"method": "eq14-quartic"}),
    ]:
        t0 = time.perf_counter()
        op = LocalizedLBO(v, f, progress=False, **kw)
        secs = time.perf_counter() - t0
        a = to_scipy(op)
        off = a - sp.diags(a.diagonal())
        neg = (off.data < 0).mean()
        h = mean_curvature(v, f, operator=op).numpy()
        print(
            f"| {name} | {secs:.1f} s | {op.ball_sizes.mean():.0f} | {op.nnz:,} | {neg:.1%} | {np.abs(h - 1).max():.2e} |",
            flush=True,
        )
    t0 = time.perf_counter()
    cot = CotanLaplacian(v, f)
    secs = time.perf_counter() - t0
    hn = cot(torch.from_numpy(v)).numpy() / 2
    h = -(hn * vertex_normals(v, f)).sum(1)
    print(
        f"| cotangent (mixed Voronoi) | {secs:.2f} s | 7 | {cot.nnz:,} | 0.0% | {np.abs(h - 1).max():.2e} |", flush=True
    )
    v, f = jittered_sphere(3, args.jitter)
    print("\n642-vertex jittered sphere: spectrum of L (eigenvalues of Delta are <= 0)")
    print(
        "| operator | max Re(eigenvalue) | spectral radius | explicit Euler step bound 2 / radius (exact for a real spectrum) |"
    )
    print("|---|---|---|---|")
    for name, kw in [("eq. (14)", {}), ("quartic correction", {"method": "eq14-quartic"})]:
        a = to_scipy(LocalizedLBO(v, f, progress=False, **kw)).toarray()
        ev = np.linalg.eigvals(a)
        radius = np.abs(ev).max()
        print(f"| {name} | {ev.real.max():.3g} | {radius:.4g} | {2 / radius:.3g} |")


if __name__ == "__main__":
    main()
