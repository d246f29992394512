"""One group of local-fit rows at one (order, stencil size): stencil, frame, fits, per-row level.

The weights stage of :func:`torch_lbo.fit.rows.fit_operator` (formula and the per-row choice of
order in that module's docstring): dense (R, k) stencils through the surface
(:mod:`torch_lbo.neighbourhoods.surface`), weighted-PCA frames and design matrices, the order-m, order-2 and
fallback weights (:mod:`torch_lbo.fit._kernels`), and the a-posteriori level of each row with
the reason it fell back (:mod:`torch_lbo.fit.reasons`).
"""

from __future__ import annotations

import numpy as np

from ..mesh.geometry import monomial_exponents
from ..neighbourhoods.surface import balanced_stencil_arrays, stencil_arrays
from . import reasons as why
from ._kernels import curvature_norm, fit_weights, frames_design, orders_agree
from .scale import curvature_scale_rows, fails_resolution

__all__ = ["choose_level", "default_neighbours", "fit_group"]

#: order-m rows with a stability constant above this (typical rows: 40-110) are refitted once on more
#: neighbours, and the refit is kept if better conditioned (stencils on a few lines, refined meshes)
_RETRY_STABILITY = 1e3

#: the stability bounds (``max_stability`` and the retry bound) of the one-sided boundary rows of
#: the higher boundary order are this many times larger: their typical S is 30-150x the interior's
#: (measured, order 6 on 48 neighbours: median 1.4e3 on a cap, 6.9e3 on a square's straight edges)
_ONE_SIDED_STABILITY = 10.0

#: the curvature-scale search of the unresolved rows goes up to this many times the k-nearest radius
_MAX_SCALE_GROWTH = 4.0

#: default stencil size per order (entries per row): about twice the number of monomials.
_DEFAULT_K = {2: 14, 3: 20, 4: 28, 5: 40, 6: 48}


def default_neighbours(order: int) -> int:
    """Default stencil size (the row's vertex included) for a fit of the given order."""
    if order not in _DEFAULT_K:
        raise ValueError(f"order must be an integer in 2..6, got {order!r}")
    return _DEFAULT_K[order]


def fit_group(v, graph, r, order, k, opts, one_sided=False, balanced=0):
    """Dense (R, k) columns (n in empty slots) and values, level, reason (int8 codes of
    :mod:`torch_lbo.fit.reasons`), radius, reaches and the ``unstable`` mask (order-m weights not
    finite, not stable or above the retry bound) and the order-m stability constants of the rows r
    at one (order, k); ``balanced`` > 0: on k vertices spread over the ``balanced * k`` nearest
    (:func:`~torch_lbo.neighbourhoods.surface.balanced_stencil_arrays`) instead of the k nearest."""
    (support, weight_power, min_normal_dot, adaptive, max_stability, consistency, max_curvature, resolved, block,
     curvature_scale) = opts  # fmt: skip
    scale = _ONE_SIDED_STABILITY if one_sided else 1.0
    limit_hi, limit_retry = max_stability * scale, _RETRY_STABILITY * scale
    n = v.shape[0]
    expo = monomial_exponents(order)
    nmon = expo.shape[0]
    k2 = default_neighbours(2)
    nrm = graph.normals
    # dense (R, k): sorted columns, empty slots (n, inf) last
    if balanced:
        all_cols, all_dist = balanced_stencil_arrays(graph, r, k, min_normal_dot, balanced)
    else:
        all_cols, all_dist = stencil_arrays(graph, r, k, min_normal_dot)
    keep = all_cols < n
    cnt = keep.sum(1)
    level = np.full(r.size, order, dtype=np.int8)
    reason = np.full(r.size, why.NONE, dtype=np.int8)
    unstable = np.zeros(r.size, dtype=bool)
    stability = np.full(r.size, np.inf)
    values = np.zeros(all_cols.shape)
    radius = np.zeros(r.size)
    reaches = np.zeros(r.size, dtype=bool)
    for b0 in range(0, r.size, block):
        b1 = min(b0 + block, r.size)
        rb = r[b0:b1]
        kb = max(int(cnt[b0:b1].max()), 1)
        dist = all_dist[b0:b1, :kb]
        cols = np.where(keep[b0:b1, :kb], all_cols[b0:b1, :kb], 0)
        mask = np.isfinite(dist)
        radius[b0:b1] = np.max(np.where(mask, dist, 0.0), axis=1)
        reaches[b0:b1] = (graph.on_boundary[cols] & mask).any(1)
        eps = support * radius[b0:b1]
        lonely = eps <= 0
        eps = np.where(lonely, 1.0, eps)
        x0 = v[rb]
        pts = (v[cols] - x0[:, None, :]) / eps[:, None, None]
        base = np.where(mask, 1 - np.minimum(dist / eps[:, None], 1.0), 0.0)
        wt = np.square(np.square(base)) if weight_power == 4 else base**weight_power  # 4: no pow()
        uu, vv, zz, pmat = frames_design(pts, wt, nrm[rb], expo)
        check_resolution = order > 2 and adaptive and resolved > 0
        with np.errstate(all="ignore"):
            if check_resolution:
                # order 2 on the same stencil and weights comes from the order-m factorisation
                w_hi, info_hi, info_mid = fit_weights(pmat, wt, zz, nmon, 6)
            else:
                w_hi, info_hi = fit_weights(pmat, wt, zz, nmon)
            # order 2 on the k2 nearest of the stencil (more local: thin and coarse features)
            dmask = np.where(mask, dist, np.inf)
            dk2 = np.partition(dmask, min(k2, kb) - 1, axis=1)[:, min(k2, kb) - 1]
            dk2 = np.where(np.isfinite(dk2), dk2, eps / support)
            q = np.where(dk2 > 0, support * dk2 / eps, 1.0)  # eps2 / eps
            wt2 = np.where(mask, (1 - np.minimum(dist / (eps * q)[:, None], 1.0)) ** 2, 0.0)
            w_lo, info_lo = fit_weights(pmat, wt2, zz, 6)
            # positive fallback: phi_p scaled so that u^2 + v^2 maps to 4
            rr = uu * uu + vv * vv
            den = np.einsum("rk,rk->r", wt2, rr)
            w_pos = wt2 * (4 / np.where(den > 0, den, 1.0))[:, None]
        offd = (cols != rb[:, None]) & mask
        curv_lo = curvature_norm(info_lo)
        choice, stable, s_hi, code = choose_level(
            w_hi, w_lo, curv_lo, pts, offd, q, order, adaptive, (limit_hi, max_stability), consistency, max_curvature
        )
        if check_resolution:
            # order m fits the height no better than order 2 on the same stencil: the stencil sees
            # a kink, noise or detail it does not resolve (residuals at rounding level, e.g. on a
            # plane, say nothing: floor in units of eps) ...
            # ... unless the stencil is wider than the curvature radius (a very coarse mesh, where
            # order 2 is no steadier: icosphere 1, |H - 1| 0.47 instead of 0.24) or what order 2
            # misses is a smooth surface's Taylor remainder (a coarse mesh of a thin tube, whose
            # wide stencil no order fits much better): scale.fails_resolution
            unres = (choice == order) & fails_resolution(info_hi[:, 3], info_mid, resolved)
            # such rows get order 2 on the whole stencil with the smoother (1 - d/eps)^2 weights:
            # with the fit's sharper weights it still resolves a chord-midpoint kink (measured)
            idx = np.flatnonzero(unres)
            w_un = np.zeros((idx.size, kb))
            if idx.size:
                smooth = np.square(base[idx])
                with np.errstate(all="ignore"):
                    w_un, _ = fit_weights(pmat[idx], smooth, zz[idx], 6)
                good = np.isfinite(w_un).all(1) & (np.abs(np.where(offd[idx], w_un, 0.0)).sum(1) <= max_stability)
                idx, w_un = idx[good], w_un[good]
            choice[idx] = 2
            code[idx] = why.UNRESOLVED
            # ... and, where that fit succeeds, at the surface's curvature scale instead of the
            # mesh's spacing (fit_scale): what a retriangulation of the same surface agrees on
            # (the rows at order 2 by the consistency test too: a crease or a feature the size of
            # the stencil is not resolved either; their search starts at their own k2 stencil)
            rescaled = None
            cand = np.flatnonzero((choice == 2) & ~lonely & (den > 0))
            if cand.size and curvature_scale > 0:
                start = np.where(unres[cand], radius[b0:b1][cand], dk2[cand])
                stop = _MAX_SCALE_GROWTH * radius[b0:b1][cand]
                rescaled = (
                    cand,
                    *curvature_scale_rows(
                        v,
                        graph,
                        rb[cand],
                        start,
                        stop,
                        k,
                        expo,
                        support=support,
                        min_normal_dot=min_normal_dot,
                        max_stability=max_stability,
                        consistency=consistency,
                        resolved=resolved,
                        target=curvature_scale,
                    ),
                )
        choice[lonely | (den <= 0)] = -1
        code[lonely | (den <= 0)] = why.LONELY
        # order m's weights where it passed (code none); with order 2 asked, a row whose order-m fit
        # failed is at level 2 too, on the k2 nearest (w_lo), not on the failed weights
        hi = (choice == order) & (code == why.NONE)
        w = np.where(hi[:, None], w_hi, np.where((choice == 2)[:, None], w_lo, w_pos))
        if check_resolution:
            w[idx] = w_un
        w = np.where(offd & (choice >= 0)[:, None], w, 0.0) / (eps * eps)[:, None]
        w[~offd] = 0.0
        # the row's own vertex is always in its stencil: the diagonal makes the row sum exactly 0
        w[np.arange(b1 - b0), np.argmax(cols == rb[:, None], axis=1)] = -w.sum(1)
        values[b0:b1, :kb] = w
        if check_resolution and rescaled is not None:
            idx_s, cs_cols, cs_vals, cs_radius, cs_level, cs_ok = rescaled
            at = b0 + idx_s[cs_ok]
            all_cols[at], values[at], radius[at] = cs_cols[cs_ok], cs_vals[cs_ok], cs_radius[cs_ok]
            choice[idx_s[cs_ok]] = cs_level[cs_ok]
            code[idx_s[cs_ok]] |= why.CURVATURE_SCALE
            reaches[at] = (graph.on_boundary[np.minimum(cs_cols[cs_ok], n - 1)] & (cs_cols[cs_ok] < n)).any(1)
        level[b0:b1] = choice
        reason[b0:b1] = code
        unstable[b0:b1] = ~lonely & ((~stable & (choice < order)) | (s_hi > limit_retry))
        stability[b0:b1] = s_hi
    return {
        "cols": all_cols,
        "vals": values,
        "level": level,
        "reason": reason,
        "radius": radius,
        "reaches": reaches,
        "unstable": unstable,
        "stability": stability,
    }


def choose_level(w_hi, w_lo, curv_lo, pts, offd, q, order, adaptive, limits, consistency, max_curvature):
    """Per-row level (order, 2 or 0, module docstring), whether the order-m weights were finite
    and stable, their stability constant (inf where not finite) and the reason code (int8,
    :mod:`torch_lbo.fit.reasons`: why order m was rejected at level 2, why order 2 was at level 0).
    ``limits``: the stability bounds of order m and of order 2. Weights in units of eps;
    q = eps2 / eps; curv_lo = |II| (Frobenius) of the order-2 chart."""
    fin_hi = np.isfinite(w_hi).all(1)
    fin_lo = np.isfinite(w_lo).all(1)
    w_hi = np.where(offd, np.nan_to_num(w_hi, nan=0.0, posinf=0.0, neginf=0.0), 0.0)
    w_lo = np.where(offd, np.nan_to_num(w_lo, nan=0.0, posinf=0.0, neginf=0.0), 0.0)
    s_hi = np.abs(w_hi).sum(1)
    s_lo = np.abs(w_lo).sum(1) * q * q
    lx_hi = np.matmul(w_hi[:, None, :], pts)[:, 0]
    lx_lo = np.matmul(w_lo[:, None, :], pts)[:, 0]
    n_lo = np.linalg.norm(lx_lo, axis=1)
    limit_hi, limit_lo = limits
    stable_lo = fin_lo & (s_lo <= limit_lo)
    ok_lo = stable_lo & (n_lo * q <= max_curvature)
    stable = fin_hi & (s_hi <= limit_hi)
    if not adaptive:
        ok_hi = fin_hi
        ok_lo = stable_lo = fin_lo
    else:
        ok_hi = stable.copy()
        if order > 2:
            # relative to the curvature norm, not |H|: H ~ 0 on a curved surface (a saddle) must not
            # reject a good order-m row (both in units of 1/eps)
            ok_hi &= orders_agree(lx_hi, lx_lo, curv_lo, consistency)
        ok_hi &= ok_lo | (order > 2)
    s_hi = np.where(fin_hi, s_hi, np.inf)
    level = np.where(ok_hi, order, np.where(ok_lo, 2, 0)).astype(np.int8)
    # why: at level 2 the first test order m failed; at level 0 the one order 2 failed
    failed_hi = np.where(~(stable if adaptive else fin_hi), why.UNSTABLE, why.INCONSISTENT)
    failed_lo = np.where(stable_lo, why.CURVATURE, why.ORDER2_UNSTABLE)
    code = np.where(ok_hi, why.NONE, np.where(ok_lo, failed_hi, failed_lo)).astype(np.int8)
    return level, stable, s_hi, code
