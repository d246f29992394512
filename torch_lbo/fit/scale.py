"""The curvature scale of the local-fit rows that the mesh does not resolve.

Where the per-row order choice of :func:`torch_lbo.fit.group.fit_group` ends at order 2 (the
resolution test finds that the k-nearest stencil sees a kink, noise or detail, or the order-4
and order-2 values disagree), a fit at the mesh's spacing measures the triangulation, not the
surface: on a 1-to-4 chord-midpoint refinement (the same polyhedron) the stencil halves and the
curvature of every old vertex (a cone) grows; on a noisy mesh the noise's curvature grows like
1 / spacing^2. Such a row is fitted instead at a radius that is a length of the surface, not of
the mesh:

    R* = the smallest R >= rho with  R |II(R)| = c   (default c = 1: the curvature radius),

``rho`` the radius of the row's own stencil, ``|II(R)|`` the Frobenius norm of the Hessian of an
order-2 height fit over the vertices within R (weights (1 - d/eps)^2, eps = support R), searched on
5 radii from rho to 4x the k-nearest radius (geometric) and interpolated in log R; where R |II|
stays below c, R* is the largest; where noise makes R |II| fall below c first, R* is searched from
its minimum (:func:`_crossing`). Measured on the bunny of ``tests/data`` (1,241 vertices): at a
given R, |II(R)| agrees across the mesh, its 1-to-4 refinements and its decimation to half (median
R|II| 0.90 / 0.88 / 0.89 at R = 3 edges), and so does R* (median ratio 0.98-1.18 between meshes).

At R* the row is the group's order m if that resolves the surface there (the resolution test at
R*: a noisy or decimated smooth surface is resolved at a few spacings), else order 2, each fitted
on k of the vertices within R* chosen by farthest-point sampling from the row's vertex: the row
keeps its width, so the operator stays compact. A resolved surface has no such rows, so
convergence on resolved meshes is untouched: this is the "robust where not resolved" half of the
default operator.
"""

from __future__ import annotations

import numpy as np

from ..mesh.geometry import monomial_exponents
from ..neighbourhoods.surface import farthest_point_stencils, stencil_arrays
from ._kernels import curvature_norm, fit_weights, frames_design, orders_agree

__all__ = ["curvature_scale_rows", "fails_resolution", "smooth_remainder"]

#: radii searched per row, geometrically from its start to its stop radius
SCALE_STEPS = 5

#: rows per batch (the order-m design matrices of 16 k candidates: ~27 MB per 512 rows)
_BLOCK = 512

#: candidates searched per row, in units of k: (max step)^2 = 16 times the stencil's area
_SEARCH_FACTOR = 16

#: the resolution test applies to stencils with eps |II| at most this (eps below ~the curvature
#: radius; beyond, order 2 is no steadier: icosphere 1, |H - 1| 0.47 instead of 0.24)
MAX_UNRESOLVED_CURVATURE = 2.0

#: an order-2 height residual at most this times (eps |II|)^3 (units of eps) is the Taylor remainder
#: of a smooth surface, not noise or a kink: measured 0.0007-0.0011 on tori of tube radius 0.3 and
#: 0.4 at ~640 vertices (regular, jittered, random-point; eps |II| 1.7-2.0), against 0.004-0.06
#: (10th-50th percentile) on the bunny's unresolved rows and its 1-to-4 refinements, 0.07-0.18 on
#: a noisy scanned sphere
SMOOTH_REMAINDER = 0.002

_QUADRATIC = monomial_exponents(2)


def smooth_remainder(info_mid: np.ndarray) -> np.ndarray:
    """(R,) rows whose order-2 height fit (a :func:`fit_weights` info array, units of eps) misses
    by no more than a smooth surface's Taylor remainder, ``resid <= SMOOTH_REMAINDER (eps |II|)^3``.

    Where the stencil is wide against the curvature radius (a coarse mesh of a thin tube: eps |II|
    near 2), order 4 cannot fit the height much better than order 2 either (their residuals scale
    like (eps |II|)^3 and (eps |II|)^5), so the resolution test alone would call a smooth surface
    unresolved; noise, a kink or detail leave a residual 4-100x larger than this.
    """
    return info_mid[:, 3] <= SMOOTH_REMAINDER * curvature_norm(info_mid) ** 3


def fails_resolution(resid_hi: np.ndarray, info_mid: np.ndarray, resolved: float) -> np.ndarray:
    """(R,) the resolution test of an order-m row (docs/local-fit.md, rule 3): its height fit's
    residual ``resid_hi`` (R,) exceeds ``resolved`` times the order-2 fit's on the same stencil and
    weights (``info_mid``, a :func:`fit_weights` info array, units of eps): the stencil sees a kink,
    noise or detail it does not resolve. Not failed below a rounding floor of the residual (a
    plane), where the stencil is wider than the curvature radius (eps |II| > MAX_UNRESOLVED_CURVATURE:
    order 2 is no steadier there), nor where the residual is a smooth surface's Taylor remainder
    (:func:`smooth_remainder`)."""
    fails = (resid_hi > resolved * info_mid[:, 3]) & (info_mid[:, 3] > 1e-9)
    fails &= curvature_norm(info_mid) <= MAX_UNRESOLVED_CURVATURE
    return fails & ~smooth_remainder(info_mid)


def _fit(pts, dist, radius, normals, support, power, expo, nm_low=0):
    """Weighted fits on the points within ``radius`` (R,), weights (1 - d/eps)^power, eps =
    support * radius, in the monomials ``expo``: :func:`~torch_lbo.fit._kernels.fit_weights`'s
    outputs (weights (R, K) in units of eps, info, [info of the low fit]) and eps. The points within
    a radius must come first in each row (``dist`` ascending, or the taken slots first): only the
    prefix of slots within some row's radius is fitted."""
    full = dist.shape[1]
    # a multiple of 4 (the normal matrix's sums run in 4 interleaved chains with a serial tail): a
    # row's value then does not depend on the other rows of its batch, bitwise, for any grouping
    width = -(-max(int((dist <= radius[:, None]).sum(1).max()), 1) // 4) * 4
    if width > full:
        pts = np.pad(pts, ((0, 0), (0, width - full), (0, 0)))
        dist = np.pad(dist, ((0, 0), (0, width - full)), constant_values=np.inf)
    pts, dist = pts[:, :width], dist[:, :width]
    eps = support * radius
    base = np.where(dist <= radius[:, None], 1 - np.minimum(dist / eps[:, None], 1.0), 0.0)
    wt = np.square(base) if power == 2 else np.square(np.square(base))
    _, _, zz, pmat = frames_design(pts / eps[:, None, None], wt, normals, expo)
    w, *info = fit_weights(pmat, wt, zz, expo.shape[0], nm_low)
    w = np.pad(w, ((0, 0), (0, max(full - width, 0))))[:, :full]
    return (w, *info, eps)


def curvature_scale_rows(
    v,
    graph,
    rows,
    start,
    stop,
    k,
    expo_hi,
    *,
    support,
    min_normal_dot,
    max_stability,
    consistency,
    resolved,
    target=1.0,
    search=_SEARCH_FACTOR,
):
    """The rows ``rows`` (R,) at a scale of the surface (module docstring).

    Parameters
    ----------
    v : (V, 3) float64 vertices; graph : :class:`~torch_lbo.neighbourhoods.surface.SurfaceGraph`
    rows : (R,) int64
    start, stop : (R,) the radii searched, ``SCALE_STEPS`` points from ``start`` to ``stop``
        geometrically (the candidates are the ``16 k`` nearest: ``stop`` <= 4x the k-nearest radius)
    k : entries per row (m); expo_hi : (N, 2) the monomials of the group's order m, tried at the
        larger radii
    support, min_normal_dot, max_stability, consistency, resolved : the options of
        :func:`torch_lbo.fit.rows.fit_operator` of the same names
    target : c, the value of R |II(R)| at R* (dimensionless)
    search : the candidates per row, in units of k (the ``search * k`` nearest through the surface);
        ``stop`` beyond their reach fits at the reach

    Returns
    -------
    cols : (R, k) int64 sorted, V in empty slots; vals : (R, k) float64 (row sums 0, physical units);
    radius : (R,) the radius used; level : (R,) int8, ``order`` where resolved at that radius, else 2;
    ok : (R,) bool, False where the fit is not finite or not stable (keep the caller's row there)
    """
    opts = (support, min_normal_dot, max_stability, consistency, resolved, target, search)
    block = max(16, _BLOCK * _SEARCH_FACTOR // max(search, 1))  # the same memory per block for any search
    parts = [
        _scale_block(v, graph, rows[b : b + block], start[b : b + block], stop[b : b + block], k, expo_hi, opts)
        for b in range(0, rows.size, block)
    ]
    if not parts:
        return _scale_block(v, graph, rows, start, stop, k, expo_hi, opts)
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(5))


def _scale_block(v, graph, rows, start, stop, k, expo_hi, opts):
    """One block of :func:`curvature_scale_rows` (``opts``: its keyword options, in its order)."""
    support, min_normal_dot, max_stability, consistency, resolved, target, search = opts
    n = v.shape[0]
    order = int(expo_hi.sum(1).max())
    cols_b, dist_b = stencil_arrays(graph, rows, search * k, min_normal_dot)
    # nearest first (ties by index): each radius's fit then runs over a prefix of the slots only
    by_dist = np.argsort(dist_b, axis=1, kind="stable")
    cols_b, dist_b = np.take_along_axis(cols_b, by_dist, 1), np.take_along_axis(dist_b, by_dist, 1)
    keep = cols_b < n
    cols0 = np.where(keep, cols_b, 0)
    pts = v[cols0] - v[rows][:, None, :]
    dist = np.where(keep, dist_b, np.inf)
    nrm = graph.normals[rows]
    ratio = np.maximum(stop / np.maximum(start, 1e-300), 1.0)
    grid = start[:, None] * ratio[:, None] ** (np.arange(SCALE_STEPS) / (SCALE_STEPS - 1))[None, :]
    # per radius: R |II(R)| of an order-2 fit (eps |II| / support, from the eps-scaled fit)
    curv = np.zeros(grid.shape)
    with np.errstate(all="ignore"):
        if np.all(stop <= start):  # a fixed radius (min_radius): every grid point is the start
            radius = start.astype(np.float64)
        else:
            for j in range(SCALE_STEPS):
                _, info, _ = _fit(pts, dist, grid[:, j], nrm, support, 2, _QUADRATIC)
                curv[:, j] = curvature_norm(info) / support
                if j == 0:  # noise, not a smooth surface's remainder, at the row's own radius
                    noisy = ~smooth_remainder(info)
            radius = _crossing(grid, np.nan_to_num(curv, nan=0.0), target, noisy)
        # order m where it resolves the surface at R* (the resolution test of fit_group there)
        _, hi, mid, _ = _fit(pts, dist, radius, nrm, support, 4, expo_hi, 6)
    hi_ok = (hi[:, 3] <= resolved * mid[:, 3]) | smooth_remainder(mid)
    hi_ok &= curvature_norm(mid) <= MAX_UNRESOLVED_CURVATURE
    level = np.where(hi_ok, order, 2).astype(np.int8)
    # m points within the radius, spread out; the fit on them
    sel_cols, sel_dist, slots0, taken = farthest_point_stencils(
        cols_b, dist, pts, keep & (dist <= radius[:, None]), k, n
    )
    sel_pts = np.take_along_axis(pts, slots0[:, :, None], axis=1)
    eps = support * radius
    offd = taken & (sel_cols != rows[:, None])
    with np.errstate(all="ignore"):
        w, info_lo, _ = _fit(sel_pts, sel_dist, radius, nrm, support, 2, _QUADRATIC)
        w = np.where(offd, w, 0.0)
        at = np.flatnonzero(level == order)
        if at.size:
            w_hi = np.where(offd[at], _fit(sel_pts[at], sel_dist[at], radius[at], nrm[at], support, 4, expo_hi)[0], 0.0)
            # and where it agrees with order 2, as in fit_group's consistency test (units of 1/eps):
            # a crease inside the larger stencil can pass the resolution test, not this one
            scaled = sel_pts[at] / eps[at][:, None, None]
            lx_hi = np.einsum("rk,rkd->rd", np.nan_to_num(w_hi), scaled)
            lx_lo = np.einsum("rk,rkd->rd", np.nan_to_num(w[at]), scaled)
            good = np.isfinite(w_hi).all(1) & (np.abs(w_hi).sum(1) <= max_stability)
            good &= orders_agree(lx_hi, lx_lo, curvature_norm(info_lo[at]), consistency)
            w[at[good]] = w_hi[good]
            level[at[~good]] = 2
    need = np.where(level == 2, 6, expo_hi.shape[0])
    ok = np.isfinite(w).all(1) & (np.abs(w).sum(1) <= max_stability) & (taken.sum(1) >= need)
    w = np.nan_to_num(w) / (eps * eps)[:, None]
    w[~taken] = 0.0
    w[np.arange(rows.size), np.argmax(sel_cols == rows[:, None], axis=1)] = -w.sum(1)
    # columns sorted (empty slots, V, last), values along
    order_ = np.argsort(sel_cols, axis=1, kind="stable")
    return np.take_along_axis(sel_cols, order_, 1), np.take_along_axis(w, order_, 1), radius, level, ok


def _crossing(grid, curv, target, noisy=None):
    """(R,) the first radius of ``grid`` (R, J) where ``curv`` reaches ``target``, interpolated
    linearly in log R between grid points; the first radius searched if already there, the last if
    never. Searched from the start, or from the minimum of ``curv`` on the rows ``noisy`` (R,) bool
    where that minimum is below ``target``.

    Why from the minimum there: noise makes R |II(R)| *fall* with R (an order-2 fit over radius R
    sees noise sigma as curvature ~ sigma h / R^3) before the surface's own curvature makes it
    rise, so a noisy row is above the target at its own stencil and was measured there, on its noise
    (a sphere with radial noise of 0.2 edge: 1,216 of 10,242 rows with |H - 1| > 2; docs/local-fit.md,
    "Noise"). ``noisy``: the order-2 residual at the first radius is no smooth Taylor remainder
    (:func:`smooth_remainder`); a smooth narrow peak (Table 1's F6) falls too, and keeps the start.
    A feature above the target at every radius (a scan's ear) keeps the start as well."""
    dip = (curv.min(1) < target) & (False if noisy is None else noisy)
    j_min = np.where(dip, np.argmin(curv, axis=1), 0)
    after = np.arange(grid.shape[1])[None, :] >= j_min[:, None]
    above = (curv >= target) & after
    first = np.where(above.any(1), np.argmax(above, axis=1), grid.shape[1] - 1)
    j = np.maximum(first, 1)
    r = np.arange(grid.shape[0])
    c0, c1 = curv[r, j - 1], curv[r, j]
    t = np.clip((target - c0) / np.where(c1 > c0, c1 - c0, 1.0), 0.0, 1.0)
    interp = grid[r, j - 1] * (grid[r, j] / grid[r, j - 1]) ** t
    at_min = first == j_min
    return np.where(at_min & above.any(1), grid[r, first], np.where(above.any(1), interp, grid[:, -1]))
