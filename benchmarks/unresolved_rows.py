"""Which rows the resolution test calls unresolved, and what their fallback costs (issue #23).

    PYTHONPATH=. OMP_NUM_THREADS=1 python benchmarks/unresolved_rows.py [--seeds 100 101 102 103]

On the coarse benchmark's ellipsoid (1.5, 1, 0.6) at 642 vertices, jittered and random-point
(``coarse.py``'s meshings, seed ``s``), and on the shipped bunny: the rows that fail the
resolution test (``fit.scale.fails_resolution``) with, per row, the statistics a test telling a
smooth-but-coarse stencil from mesh-scale detail could use: the order-4 / order-2 height residual
ratio, the smooth-remainder ratio resid2 / (eps |II|)^3, eps |II|, the relative difference of the
fixed order-4 value n . L4 x from the intrinsic Delaunay row's, and the exponent of the order-4
height residual between 28- and 48-point stencils (weighted least squares in the vertex normal's
tangent plane). On the ellipsoids also each such row's error of |H|: the default's fallback
against the fixed order-4 fit. docs/local-fit.md ("Other seeds") quotes this run.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch

import torch_lbo
import torch_lbo.fit.group as fit_group_module
from torch_lbo.fit._kernels import curvature_norm
from torch_lbo.fit.rows import fit_operator
from torch_lbo.mesh.geometry import monomial_exponents, monomials, tangent_basis
from torch_lbo.neighbourhoods.surface import SurfaceGraph, stencil_arrays

sys.path.insert(0, str(Path(__file__).resolve().parent))
import coarse  # noqa: E402
import real_meshes  # noqa: E402
import remeshing  # noqa: E402


def resolution_inputs(v, f):
    """(V,) the resolution test's verdict and its inputs for the interior order-4 rows of the
    plain fit: residual ratio, resid2, eps |II| (the test's own arrays, recorded as it runs)."""
    seen = []
    test = fit_group_module.fails_resolution

    def record(resid_hi, info_mid, resolved):
        out = test(resid_hi, info_mid, resolved)
        seen.append(
            (out.copy(), resid_hi / np.maximum(info_mid[:, 3], 1e-300), info_mid[:, 3], curvature_norm(info_mid))
        )
        return out

    fit_group_module.fails_resolution = record
    try:
        torch_lbo.LocalizedLBO(v, f, progress=False, referee=False)
    finally:
        fit_group_module.fails_resolution = test
    return seen[0]  # the first group: every interior row of a closed mesh


def residual_exponent(v, f, k1=28, k2=48):
    """(V,) d log(order-4 height residual) / d log(stencil radius) between k1 and k2 neighbours."""
    graph = SurfaceGraph(v, f)
    rows = np.arange(len(v))
    expo = monomial_exponents(4)
    e1, e2 = tangent_basis(graph.normals)
    out = []
    for k in (k1, k2):
        cols, dist = stencil_arrays(graph, rows, k, 0.0)
        valid = cols < len(v)
        c = np.where(valid, cols, 0)
        eps = 1.1 * np.where(valid, dist, 0).max(1)
        rel = (v[c] - v[:, None]) / eps[:, None, None]
        u, w = np.einsum("rki,ri->rk", rel, e1), np.einsum("rki,ri->rk", rel, e2)
        z = np.einsum("rki,ri->rk", rel, graph.normals)
        root = np.where(valid, 1 - np.minimum(dist / eps[:, None], 1), 0) ** 2  # sqrt of (1 - d/eps)^4
        design = monomials(u, w, expo) * root[..., None]
        q, _ = np.linalg.qr(design)
        rhs = z * root
        resid = rhs - np.einsum("rkm,rm->rk", q, np.einsum("rkm,rk->rm", q, rhs))
        out.append((np.sqrt((resid**2).sum(1) / (root**2).sum(1)) * eps, eps))
    (r1, e1_), (r2, e2_) = out
    return np.log(np.maximum(r2, 1e-300) / np.maximum(r1, 1e-300)) / np.log(e2_ / e1_)


def probe(name, v, f, exact=None):
    unresolved, ratio, resid2, eps_ii = resolution_inputs(v, f)
    idx = np.flatnonzero(unresolved)
    ip, ix, vals, _ = fit_operator(v, f, None, order=4, adaptive=False)
    l4 = sp.csr_matrix((vals, ix, ip), shape=(len(v), len(v))) @ v
    lc = torch_lbo.diffusion_operator(v, f)(torch.as_tensor(v)).numpy()
    n = l4 / np.linalg.norm(l4, axis=1, keepdims=True)
    a, c = (l4 * n).sum(1), (lc * n).sum(1)
    agree = np.abs(a - c) / np.maximum(np.abs(a), np.abs(c))
    expo = residual_exponent(v, f)

    def pct(x, q=(10, 50, 90)):
        return "/".join(f"{y:.3g}" for y in np.percentile(x, q)) if x.size else "-"

    line = (
        f"{name:26s} V={len(v)} unresolved {idx.size}: ratio {pct(ratio[idx])}  resid2/(eps|II|)^3 "
        f"{pct(resid2[idx] / eps_ii[idx] ** 3)}  eps|II| {pct(eps_ii[idx])} (>= 1.1: "
        f"{(eps_ii[idx] >= 1.1).mean() if idx.size else 0:.2f})  |L4 - intrinsic| {pct(agree[idx])}  "
        f"residual exponent {pct(expo[idx])}  (percentiles 10/50/90)"
    )
    if exact is not None and idx.size:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            d = torch_lbo.LocalizedLBO(v, f, progress=False)(torch.as_tensor(v)).numpy()
        err_default = np.abs(np.linalg.norm(d, axis=1) / 2 - np.abs(exact))
        err_order4 = np.abs(np.abs(a) / 2 - np.abs(exact))
        line += f"  |H| error on those rows: default {err_default[idx].mean():.3f}, fixed order 4 {err_order4[idx].mean():.3f}"
    print(line, flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102, 103])
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", message=".*fell back.*")
    shape = coarse.SHAPES["ellipsoid"]
    for meshing in ("jittered", "random"):
        for s in args.seeds:
            v, f = remeshing.mesh_shape(shape, meshing, 3, np.random.default_rng(s))
            probe(f"ellipsoid {meshing} {s}", v, f, remeshing.exact_mean_curvature(shape, v))
    v, f = real_meshes.bunny()
    probe("bunny (shipped)", v, f)
    probe("bunny decimated to 50%", *real_meshes.decimate(v, f))


if __name__ == "__main__":
    main()
