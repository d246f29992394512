r"""The local fit's tangent gradient: rows of grad f at the vertices, from the Laplacian's stencils.

For each row x, on the same stencil as the Laplacian's (the k nearest vertices through the
surface, :mod:`torch_lbo.neighbourhoods`), with the same weights (1 - d/eps)^4 and weighted-PCA
frame (a, b, n) (the same compiled kernel, :func:`torch_lbo.fit._kernels.frames_design`): one
weighted least-squares fit of the height z = h(u, v) and of the data f in the monomials of degree <= m. With the chart X(u, v) = x + u a + v b + h(u, v) n, its tangent
vectors X_u = a + h_u n, X_v = b + h_v n and metric g_ij = X_i . X_j at the origin,

    grad f(x) = sum_ij g^ij f_j X_i,      (f_u, f_v) = e_{u,v}^T M^-1 P^T Phi f,

so the row's weights are G_p = sum_ij g^ij (Phi P M^-1 e_j)_p X_i, a 3-vector per stencil vertex
(the tangent gradient in ambient coordinates; its component along the fitted normal is 0). It is
exact for every f that is a polynomial of degree <= m in the row's chart on a surface the chart
fits exactly (e.g. polynomials of degree <= m on a plane), and converges like h^m on smooth
surfaces (the first derivative of an order-m fit; docs/gradient.md).

Order per row (``level``): m where the order-m weights are finite and stable (sum_p |G_p| eps
below ``max_stability``) and the order-m height fit resolves the stencil (the Laplacian's
resolution test, :mod:`torch_lbo.fit.group`); else order 2 on the 14 nearest of the stencil; else
order 1 (the tangent plane); -1 for a vertex without neighbours (zero row).
"""

from __future__ import annotations

import numpy as np

from ..mesh.checks import check_arrays, check_rows
from ..mesh.geometry import monomial_exponents
from ..neighbourhoods.surface import SurfaceGraph, balanced_stencil_arrays, stencil_arrays
from ._kernels import frames_design, singular_normal_matrices
from .group import default_neighbours
from .rows import BALANCED_POOLS, MAX_STABILITY, RESOLVED, _check_neighbours, _check_order
from .scale import fails_resolution

__all__ = ["fit_gradient"]


def _solve_fit(pmat, wt, z, nm):
    """Weighted fit on the leading ``nm`` monomials of ``pmat`` (R, k, N), each row: the height coefficients (R, N) and the
    weights (R, k, 2) of f_u and f_v (per unit of the scaled coordinates); NaN rows where the normal
    matrix is singular (a Cholesky pivot <= MIN_PIVOT, the Laplacian kernel's rule). Jacobi-scaled
    normal equations with a tiny ridge, as the Laplacian's kernel."""
    p = pmat[:, :, :nm]
    pw = p * wt[..., None]
    m = np.einsum("rki,rkj->rij", pw, p)
    dg = np.sqrt(np.maximum(np.einsum("rii->ri", m), 1e-300))
    ms = m / dg[:, :, None] / dg[:, None, :] + 1e-15 * np.eye(nm)
    rhs = np.zeros((p.shape[0], nm, 3))
    rhs[:, :, 0] = np.einsum("rki,rk->ri", pw, z)
    rhs[:, 1, 1] = 1.0
    rhs[:, 2, 2] = 1.0
    rhs /= dg[:, :, None]
    bad = ~np.isfinite(ms).all((1, 2))
    ms[bad] = np.eye(nm)
    bad |= singular_normal_matrices(ms)  # the Laplacian kernel's rule (fit._kernels.MIN_PIVOT)
    with np.errstate(all="ignore"):
        try:
            sol = np.linalg.solve(ms, rhs)
        except np.linalg.LinAlgError:  # a singular row: solve row by row, NaN where singular
            sol = np.full(rhs.shape, np.nan)
            for i in range(ms.shape[0]):
                try:
                    sol[i] = np.linalg.solve(ms[i], rhs[i])
                except np.linalg.LinAlgError:
                    bad[i] = True
        sol /= dg[:, :, None]
        coef_h = sol[:, :, 0]
        w = np.einsum("rki,ric->rkc", pw, sol[:, :, 1:])
        resid = z - np.einsum("rki,ri->rk", p, coef_h)
        rms = np.sqrt(np.einsum("rk,rk->r", wt, resid * resid) / np.maximum(wt.sum(1), 1e-300))
    coef_h[bad] = np.nan
    w[bad] = np.nan
    return coef_h, w, rms


def _ambient_weights(coef_h, w_uv, frames):
    """(R, k, 3) ambient gradient weights sum_ij g^ij w_j X_i and the (R, 3) fitted unit normals."""
    hu, hv = coef_h[:, 1], coef_h[:, 2]
    a, b, n = frames[:, 0], frames[:, 1], frames[:, 2]
    xu = a + hu[:, None] * n
    xv = b + hv[:, None] * n
    det = 1 + hu * hu + hv * hv  # det g
    g11, g12, g22 = (1 + hv * hv) / det, -hu * hv / det, (1 + hu * hu) / det  # g^-1
    cu = g11[:, None] * w_uv[:, :, 0] + g12[:, None] * w_uv[:, :, 1]
    cv = g12[:, None] * w_uv[:, :, 0] + g22[:, None] * w_uv[:, :, 1]
    weights = cu[..., None] * xu[:, None, :] + cv[..., None] * xv[:, None, :]
    normal = np.cross(xu, xv)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    return weights, normal


def _gradient_rows(v, graph, r, cols_all, dist_all, order, support, block):
    """Dense (R, k, 3) weights, (R, 3) normals, (R,) levels of the rows ``r`` on the stencils
    ``cols_all`` / ``dist_all`` ((R, k), :func:`~torch_lbo.neighbourhoods.surface.stencil_arrays`)
    and (R,) whether their order-m weights were not finite or not stable (singular stencils)."""
    k = cols_all.shape[1]
    expo = monomial_exponents(order)
    nmon = expo.shape[0]
    values = np.zeros(cols_all.shape + (3,))
    normals = np.array(graph.normals[r], dtype=np.float64)
    level = np.full(r.size, -1, dtype=np.int8)
    unstable = np.zeros(r.size, dtype=bool)
    k2 = default_neighbours(2)
    for b0 in range(0, r.size, block):
        b1 = min(b0 + block, r.size)
        rb = r[b0:b1]
        dist = dist_all[b0:b1]
        mask = np.isfinite(dist)
        cols = np.where(mask, cols_all[b0:b1], 0)
        radius = np.max(np.where(mask, dist, 0.0), axis=1)
        lonely = radius <= 0
        eps = np.where(lonely, 1.0, support * radius)
        pts = np.where(mask[..., None], (v[cols] - v[rb][:, None, :]) / eps[:, None, None], 0.0)
        wt = np.where(mask, (1 - np.minimum(np.where(mask, dist, 0.0) / eps[:, None], 1.0)) ** 4, 0.0)
        # the Laplacian's frames and design matrix (fit._kernels), monomials last: (R, k, N)
        _, _, z, pmat, frames = frames_design(pts, wt, graph.normals[rb], expo, with_frames=True)
        pmat = pmat.transpose(0, 2, 1)
        # the order-m fit, and order 2 on the same stencil for the resolution test
        coef_m, w_m, rms_m = _solve_fit(pmat, wt, z, nmon)
        coef_mid, _, rms_2 = _solve_fit(pmat, wt, z, 6)
        # the Laplacian's resolution test (fit.scale.fails_resolution) on the order-2 chart:
        # Hessian (h_uu, h_uv, h_vv) and residual, in units of eps
        info_mid = np.stack([2 * coef_mid[:, 3], coef_mid[:, 4], 2 * coef_mid[:, 5], rms_2], 1)
        unresolved = fails_resolution(rms_m, np.nan_to_num(info_mid), RESOLVED)
        # order 2 on the k2 nearest (more local), and the tangent plane, the fallbacks
        dk2 = np.partition(np.where(mask, dist, np.inf), min(k2, k) - 1, axis=1)[:, min(k2, k) - 1]
        dk2 = np.where(np.isfinite(dk2) & (dk2 > 0), dk2, eps / support)
        wt2 = np.where(mask, (1 - np.minimum(np.where(mask, dist, 0.0) / (support * dk2)[:, None], 1.0)) ** 2, 0.0)
        coef_2, w_2, _ = _solve_fit(pmat, wt2, z, 6)
        coef_1, w_1, _ = _solve_fit(pmat, wt, z, 3)
        levels = [(order, coef_m, w_m), (2, coef_2, w_2), (1, coef_1, w_1)]
        offd = mask & (cols != rb[:, None])
        chosen = np.zeros(b1 - b0, dtype=bool)
        out = np.zeros((b1 - b0, k, 3))
        lev = np.full(b1 - b0, -1, dtype=np.int8)
        nrm = normals[b0:b1]
        for m, coef, w_uv in levels:
            weights, normal = _ambient_weights(coef, w_uv, frames)
            weights = np.where(offd[..., None], weights, 0.0)
            fin = np.isfinite(weights).all((1, 2)) & np.isfinite(normal).all(1)
            stab = np.abs(np.nan_to_num(weights, nan=np.inf)).sum((1, 2))
            ok = fin & (stab <= MAX_STABILITY) & ~chosen & ~lonely
            if m == order:
                unstable[b0:b1] = ~(fin & (stab <= MAX_STABILITY)) & ~lonely
            if m == order and order > 2:
                # the order-m height fit no better than order 2's on the same stencil: unresolved
                ok &= ~unresolved
            out[ok] = weights[ok]
            nrm[ok] = normal[ok]
            lev[ok] = m
            chosen |= ok
        out /= eps[:, None, None]
        # the row's own entry makes constants map exactly to 0
        own = np.argmax(cols == rb[:, None], axis=1)
        out[np.arange(b1 - b0), own] = -out.sum(1)
        values[b0:b1] = out
        normals[b0:b1] = nrm
        level[b0:b1] = lev
    return values, normals, level, unstable


def fit_gradient(
    vertices: np.ndarray,
    faces: np.ndarray,
    rows: np.ndarray | None = None,
    *,
    order: int = 4,
    neighbours: int | None = None,
    support: float = 1.1,
    min_normal_dot: float = 0.0,
    block: int = 4096,
    graph: SurfaceGraph | None = None,
):
    """Tangent-gradient rows of the local fit (module docstring).

    Parameters
    ----------
    vertices : (V, 3) float array, faces : (F, 3) int array
    rows : (R,) int array or None (all V)
    order : int in 2..6, the fit's order m (the Laplacian's default 4)
    neighbours : stencil size k (default :func:`torch_lbo.fit.group.default_neighbours`, 28 at order 4)
    support, min_normal_dot, block, graph : as :func:`torch_lbo.fit.rows.fit_operator`

    Returns
    -------
    indptr : (R + 1,) int64, indices : (nnz,) int32, sorted within each row (the diagonal included)
    values : (nnz, 3) float64, the ambient gradient weights: (grad f)(x_r) = sum values[e] f[indices[e]]
    normals : (R, 3) float64, the fitted surface's unit normal at each row's vertex (oriented like
        the mesh's vertex normals)
    level : (R,) int8, the order used (m, 2, 1; -1: no neighbours, zero row)
    """
    v, f = check_arrays(vertices, faces)
    r = check_rows(rows, v.shape[0])
    r = np.arange(v.shape[0], dtype=np.int64) if r is None else r
    order = _check_order(order, "order")
    k = _check_neighbours(default_neighbours(order) if neighbours is None else neighbours, order, "neighbours")
    if not support > 1:
        raise ValueError(f"support must be > 1, got {support!r}")
    graph = SurfaceGraph(v, f) if graph is None else graph
    n = v.shape[0]
    cols_all, dist_all = stencil_arrays(graph, r, k, min_normal_dot)
    values, normals, level, unstable = _gradient_rows(v, graph, r, cols_all, dist_all, order, support, block)
    # rows whose order-m fit was unstable on their k nearest (k nearest on one curve, where every fit is singular:
    # the rings next to a latitude-longitude sphere's poles): once more on k vertices spread over
    # 8, then 16 times as many nearest (the Laplacian's balanced refit, fit.rows), kept where the
    # order rises
    for pool in BALANCED_POOLS:
        lost = np.flatnonzero(unstable & (level >= 0) & (level < order))
        if lost.size == 0:
            break
        cols_b, dist_b = balanced_stencil_arrays(graph, r[lost], k, min_normal_dot, pool)
        val_b, nrm_b, lev_b, uns_b = _gradient_rows(v, graph, r[lost], cols_b, dist_b, order, support, block)
        up = lev_b > level[lost]
        at = lost[up]
        cols_all[at], dist_all[at], values[at], normals[at], level[at] = (
            cols_b[up],
            dist_b[up],
            val_b[up],
            nrm_b[up],
            lev_b[up],
        )
        unstable[lost] = uns_b & ~up  # kept: done; not kept: tried again on a larger pool
    keep = cols_all < n
    indptr = np.zeros(r.size + 1, dtype=np.int64)
    np.cumsum(keep.sum(1), out=indptr[1:])
    return indptr, cols_all[keep].astype(np.int32), values[keep], normals, level
