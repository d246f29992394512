r"""Polynomial-exact local-fit (GMLS) Laplace-Beltrami operator on triangle meshes (NumPy/SciPy).

The operator is the generalised moving least squares (GMLS) discretisation of the Laplace-Beltrami
operator on a surface sampled by the mesh vertices, after Liang & Zhao, "Solving partial
differential equations on point clouds", SIAM J. Sci. Comput. 35 (2013) A1461-A1486, and Gross,
Trask, Kuberry & Atzberger, "Meshfree methods on manifolds for hydrodynamic flows on curved
surfaces: a generalized moving least-squares (GMLS) approach", J. Comput. Phys. 409 (2020) 109340.
The sign convention is :math:`\Delta = \operatorname{div}\operatorname{grad}` (negative
semi-definite), so applied to the coordinate functions it gives the mean-curvature normal
:math:`\Delta_S \mathbf{x} = 2H\mathbf{n}` (:math:`-2\mathbf{x}/R^2` on a sphere of radius R).

Formula, for one row (vertex) x with stencil :math:`p_1..p_k` (x included):

1. Stencil: the k nearest vertices (3-D distance) among those reached from x through mesh edges
   (ring growth over the edge graph until at least ``candidate_factor * k`` vertices are reached),
   discarding vertices whose area-weighted normal opposes x's (:math:`n_p\cdot n_x \le`
   ``min_normal_dot``): two sheets a few edge lengths apart are never coupled through the air, and
   the stencil size follows the local point density (k nearest), not the mean edge length.
2. Weights :math:`\phi_p = (1 - |p - x|/\varepsilon)^2` with :math:`\varepsilon` = ``support`` times
   the distance to the farthest stencil vertex; all lengths are then scaled by :math:`\varepsilon`.
3. Frame :math:`(e_1, e_2, n)`: eigenvectors of the :math:`\phi`-weighted covariance of the
   stencil, n the one of the smallest eigenvalue, oriented by the vertex normal. Local coordinates
   :math:`(u_p, v_p, z_p)` of :math:`(p - x)/\varepsilon`.
4. One weighted least-squares problem per row in the monomials :math:`u^a v^b`, :math:`a+b \le m`
   (ordered by degree): normal matrix :math:`M = P^T \Phi P`, so the fit of any data ``f`` on the
   stencil is :math:`c = B f` with :math:`B = M^{-1} P^T \Phi`. The surface is the graph
   :math:`z = h(u, v)`, fitted with the same B (degree m): :math:`c_h = B z`.
5. With :math:`h_i, h_{ij}` the fitted gradient and Hessian of h at 0 and
   :math:`G = 1 + |\nabla h|^2`, the metric is :math:`g = I + \nabla h \nabla h^T`,
   :math:`g^{ij} = \delta_{ij} - h_i h_j / G` and the Christoffel symbols of a graph are
   :math:`\Gamma^k_{ij} = h_k h_{ij} / G`, hence

   .. math::  \Delta_S f(0) = \frac{1}{\sqrt{G}}\partial_i(\sqrt{G} g^{ij}\partial_j f)
              = g^{ij} f_{ij} - \frac{g^{ij} h_{ij}}{G}\, h_k f_k ,

   linear in the fitted gradient :math:`f_k` and Hessian :math:`f_{ij}` of f, i.e. in c. With the
   functional :math:`a` (:math:`\Delta_S f(0) = a\cdot c`) the row's weights are
   :math:`w = a^T B / \varepsilon^2 = \Phi P M^{-1} a / \varepsilon^2`: one small solve per row.
   The diagonal is set to minus the sum of the off-diagonal weights, so constants map to exactly 0.
   The operator reproduces :math:`\Delta_S` exactly on the polynomials of degree m of the fitted
   chart (on a plane: on all :math:`u^a v^b`, :math:`a + b \le m`, interior and boundary rows).

Boundary rows (vertices on a boundary edge): their stencils are one-sided, which loses the
symmetric cancellation that makes an interior fit of even order m converge like :math:`h^m`
(one-sided: :math:`h^{m-1}`, measured on a spherical cap), so they use the next even order
(``boundary_order``, 6 for m = 4, on :func:`default_neighbours` of it: 48), measured on the cap:
boundary error at or below the interior's at every level.

Robustness (a-posteriori choice of order per row, recorded in ``level``): high order amplifies what
a coarse, sharp or thin mesh does not resolve, so each row's order-m weights are accepted only if

* they are finite and their stability constant :math:`S = \varepsilon^2 \sum_{p \ne x} |w_p|` is at
  most ``max_stability`` (ill-conditioned / degenerate stencils give huge cancelling weights); a
  row failing this, or with S above 1e3 (typical rows: 40-110), is first refitted once on
  ``retry_neighbours`` (1.25 k) neighbours, kept if better conditioned, which repairs stencils
  that lie on a few lines (1-to-4 refined meshes);
* the order-m and order-2 (below) mean-curvature vectors of the row (the weights applied to the
  coordinates) agree: :math:`|L_m x - L_2 x| \le` ``consistency``
  :math:`(\max(|L_2 x|, |II_2|) + 10^{-3}/\varepsilon)`, with :math:`|II_2|` the Frobenius norm of
  the order-2 chart's Hessian (the curvature norm: a saddle with H = 0 is still curved). On a
  resolved surface their difference is the order-2 truncation error, far below this; on a crease,
  a corner or a feature of the stencil's size the fits disagree and order m is not trusted;
* order m resolves the surface: the weighted RMS residual of its height fit is at most
  ``resolved`` times that of an order-2 height fit on the same stencil. On a smooth, resolved
  surface order m fits 30-1000x better (measured: residual ratio <= 0.012 on an ellipsoid, 1e-3
  on jittered and random-point spheres); where the stencil sees a kink (chord midpoints, a
  polyhedron), noise or detail it does not resolve, it does not (ratio 0.5-0.9), and the order-2
  weights on the whole stencil are used instead (level 2): they amplify what is not resolved far
  less (median change of H under a chord-midpoint retriangulation of an ellipsoid: 0.36 -> 0.03).
  Not where the stencil is wider than the curvature radius (:math:`\varepsilon |II_2| > 2`).

Otherwise the order-2 weights (same frame and coordinates; fit on the 14 nearest vertices of the
stencil with their own support radius :math:`\varepsilon_2`) are used if finite,
:math:`S \le` ``max_stability`` and :math:`\varepsilon_2 |L_2 x| \le` ``max_curvature``; otherwise
(truly degenerate rows only) a
positive fallback :math:`w_p = c\,\phi_p` with c such that the row maps :math:`u^2 + v^2` to 4
(level 0). Rows without any neighbour are zero (level -1).
"""

from __future__ import annotations

import numpy as np

from .fit_kernels import fit_weights, frames_design
from .neighbours import SurfaceGraph, _check_mesh, _check_rows, stencil_arrays, surface_neighbours

__all__ = [
    "SurfaceGraph",
    "default_boundary_order",
    "default_neighbours",
    "fit_operator",
    "monomial_exponents",
    "surface_neighbours",
]

#: order-m rows with a stability constant above this (typical rows: 40-110) are refitted once on more
#: neighbours, and the refit is kept if better conditioned (stencils on a few lines, refined meshes)
_RETRY_STABILITY = 1e3

#: the resolution test applies to stencils with eps |II| at most this (eps below ~the curvature radius)
_MAX_UNRESOLVED_CURVATURE = 2.0

#: default stencil size per order (entries per row): about twice the number of monomials.
_DEFAULT_K = {2: 14, 3: 20, 4: 28, 5: 40, 6: 48}


def monomial_exponents(order: int) -> np.ndarray:
    """Exponents (a, b) of the monomials u^a v^b with a + b <= order, ordered by degree, shape (n, 2)."""
    return np.array([(d - b, b) for d in range(order + 1) for b in range(d + 1)], dtype=np.int64)


def default_neighbours(order: int) -> int:
    """Default stencil size (the row's vertex included) for a fit of the given order."""
    if order not in _DEFAULT_K:
        raise ValueError(f"order must be an integer in 2..6, got {order!r}")
    return _DEFAULT_K[order]


def default_boundary_order(order: int) -> int:
    """Order of the boundary rows for an interior order (the next even order, at most 6)."""
    return min(_check_order(order, "order") + 2 - order % 2, 6)


def fit_operator(
    vertices: np.ndarray,
    faces: np.ndarray,
    rows: np.ndarray | None = None,
    *,
    order: int = 4,
    neighbours: int | None = None,
    boundary_order: int | None = None,
    retry_neighbours: int | None = None,
    support: float = 1.1,
    min_normal_dot: float = 0.0,
    adaptive: bool = True,
    max_stability: float = 1e4,
    consistency: float = 0.5,
    max_curvature: float = 8.0,
    resolved: float = 0.5,
    block: int = 4096,
    graph: SurfaceGraph | None = None,
    stencil_info: bool = False,
):
    """Assemble the GMLS Laplace-Beltrami operator (rows of Delta = div grad) of a triangle mesh.

    See the module docstring for the formula, the per-row choice of order, the boundary rows and
    the retry of ill-conditioned stencils.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    rows : (R,) int array or None
        The vertices whose rows are assembled, in this order; None means all V.
    order : int
        Polynomial order m in 2..6 (4: 15 monomials, fourth-order accurate on smooth surfaces).
    neighbours : int or None
        Stencil size k (the row's vertex included); default :func:`default_neighbours` (28 for
        order 4, 14 for order 2). Must be at least 1.5 times the number of monomials.
    boundary_order : int or None
        Order of the rows of boundary vertices (one-sided stencils, which lose the symmetric
        cancellation of the interior: order m converges there like h^(m-1)), on
        :func:`default_neighbours` of it; default the next even order above m, at most 6
        (4 -> 6, 3 -> 4, 2 -> 4; ``order`` when ``neighbours`` is given). Odd orders on one-sided
        stencils were measured worse (order 5 on a cap's boundary: 6x the error of order 4).
        Must be >= ``order``.
    retry_neighbours : int or None
        Rows whose order-m weights are not finite or not stable (nearly collinear or clustered
        stencils) are refitted once on this many neighbours before falling back; default
        ``ceil(1.25 k)`` (boundary rows: 1.25 times theirs), never more than ``2 k``; 0 disables it.
    support : float
        Weight support radius in units of the farthest stencil distance (> 1).
    min_normal_dot : float
        Stencil vertices whose normal has a dot product <= this with the row's are discarded.
    adaptive : bool
        Apply the a-posteriori order choice (module docstring); False keeps order m in every row
        whose weights are finite (the fallback then only replaces non-finite rows).
    max_stability, consistency, max_curvature, resolved : float
        Thresholds of the order choice (module docstring); ``resolved=0`` disables the
        resolution test.
    block : int
        Rows per batch of small solves (peak memory about ``block * k * N * 60`` bytes).
    graph : SurfaceGraph, optional
        The mesh's normals, edge graph and boundary, precomputed once for many calls on row subsets.
    stencil_info : bool
        Also return, per row, the stencil radius (largest 3-D distance) and whether the stencil
        holds a boundary vertex.

    Returns
    -------
    indptr : (R + 1,) int64
    indices : (nnz,) int32
        Column (vertex) indices, sorted within each row, the diagonal included.
    values : (nnz,) float64
        The operator's entries; each row sums to zero.
    level : (R,) int8
        Order actually used per row: ``order`` (``boundary_order`` on boundary rows), 2, 0
        (positive fallback) or -1 (no neighbour: zero row).
    radius : (R,) float64, reaches_boundary : (R,) bool
        Only with ``stencil_info=True``.
    """
    v, f = _check_mesh(vertices, faces)
    r = _check_rows(rows, v.shape[0])
    order = _check_order(order, "order")
    k = _check_neighbours(default_neighbours(order) if neighbours is None else neighbours, order, "neighbours")
    if boundary_order is None:
        boundary_order = order if neighbours is not None else default_boundary_order(order)
    boundary_order = _check_order(boundary_order, "boundary_order")
    if boundary_order < order:
        raise ValueError(f"boundary_order must be >= order ({order}), got {boundary_order!r}")
    kb = k if boundary_order == order else default_neighbours(boundary_order)
    k_retry = int(np.ceil(1.25 * k)) if retry_neighbours is None else retry_neighbours
    if k_retry != 0:
        k_retry = _check_neighbours(k_retry, order, "retry_neighbours")
    if not support > 1:
        raise ValueError(f"support must be > 1, got {support!r}")
    if not 0 <= resolved <= 1:
        raise ValueError(f"resolved must be in [0, 1], got {resolved!r}")
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block!r}")
    if graph is None:
        graph = SurfaceGraph(v, f)
    opts = (support, min_normal_dot, adaptive, max_stability, consistency, max_curvature, resolved, block)
    # groups of rows with one (order, k) each: interior rows, then boundary rows (one-sided)
    on_b = graph.on_boundary[r]
    groups = [(np.flatnonzero(~on_b), order, k), (np.flatnonzero(on_b), boundary_order, kb)]
    if boundary_order == order:
        groups = [(np.arange(r.size), order, k)]
    parts = []
    for pos, m, kg in groups:
        if pos.size == 0:
            continue
        part = _fit_group(v, graph, r[pos], m, kg, opts)
        retry = np.flatnonzero(part["unstable"])
        kr = min(max(k_retry, int(np.ceil(1.25 * kg))), 2 * k) if k_retry else 0  # at most 2x the interior's
        if retry.size and kr:
            # ill-conditioned stencil (e.g. on a few lines): refit once on more neighbours
            again = _fit_group(v, graph, r[pos[retry]], m, kr, opts)
            # kept if order m now passes and is better conditioned (or the first fit had failed)
            took = (again["level"] == m) & (
                (part["level"][retry] < m) | (again["stability"] < part["stability"][retry])
            )
            parts.append({key: val[took] for key, val in again.items()} | {"pos": pos[retry[took]]})
            keep = np.ones(pos.size, dtype=bool)
            keep[retry[took]] = False
            part = {key: val[keep] for key, val in part.items()} | {"pos": pos[keep]}
        else:
            part["pos"] = pos
        parts.append(part)
    out = _merge(parts, r.size, v.shape[0])
    return out if stencil_info else out[:4]


def _check_order(order, name):
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order not in _DEFAULT_K:
        raise ValueError(f"{name} must be an integer in 2..6, got {order!r}")
    return int(order)


def _check_neighbours(k, order, name):
    need = int(np.ceil(1.5 * monomial_exponents(order).shape[0]))
    if isinstance(k, bool) or int(k) != k or k < need:
        raise ValueError(f"{name} must be an integer >= {need} for order {order}, got {k!r}")
    return int(k)


def _merge(parts, nrows, n):
    """CSR (indptr, indices int32, values, level, radius, reaches) of the row groups ``parts``
    (each with its row positions ``pos`` and dense (rows, k) ``cols`` / ``vals``), in row order."""
    width = max([p["cols"].shape[1] for p in parts], default=1)
    cols = np.full((nrows, width), n, dtype=np.int64)
    vals = np.zeros((nrows, width))
    level = np.full(nrows, -1, dtype=np.int8)
    radius = np.zeros(nrows)
    reaches = np.zeros(nrows, dtype=bool)
    for p in parts:
        kg = p["cols"].shape[1]
        cols[p["pos"], :kg] = p["cols"]
        vals[p["pos"], :kg] = p["vals"]
        level[p["pos"]] = p["level"]
        radius[p["pos"]] = p["radius"]
        reaches[p["pos"]] = p["reaches"]
    keep = cols < n  # empty slots come last in every row, columns sorted before them
    indptr = np.zeros(nrows + 1, dtype=np.int64)
    np.cumsum(keep.sum(1), out=indptr[1:])
    return indptr, cols[keep].astype(np.int32), vals[keep], level, radius, reaches


def _fit_group(v, graph, r, order, k, opts):
    """Dense (R, k) columns (n in empty slots) and values, level, radius, reaches and the
    ``unstable`` mask (order-m weights not finite, not stable or above the retry bound) and the
    order-m stability constants of the rows r at one (order, k)."""
    support, min_normal_dot, adaptive, max_stability, consistency, max_curvature, resolved, block = opts
    n = v.shape[0]
    expo = monomial_exponents(order)
    nmon = expo.shape[0]
    k2 = default_neighbours(2)
    nrm = graph.normals
    # dense (R, k): sorted columns, empty slots (n, inf) last
    all_cols, all_dist = stencil_arrays(graph, r, k, min_normal_dot)
    keep = all_cols < n
    cnt = keep.sum(1)
    level = np.full(r.size, order, dtype=np.int8)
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
        wt = np.where(mask, (1 - np.minimum(dist / eps[:, None], 1.0)) ** 2, 0.0)
        uu, vv, zz, pmat = frames_design(pts, wt, nrm[rb], expo)
        check_resolution = order > 2 and adaptive and resolved > 0
        with np.errstate(all="ignore"):
            if check_resolution:
                # order 2 on the same stencil and weights comes from the order-m factorisation
                w_hi, info_hi, w_mid, info_mid = fit_weights(pmat, wt, zz, nmon, 6)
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
        curv_lo = np.linalg.norm(info_lo[:, :3] * np.array([1.0, np.sqrt(2.0), 1.0]), axis=1)
        choice, stable, s_hi = _choose(
            w_hi, w_lo, curv_lo, pts, offd, q, order, adaptive, max_stability, consistency, max_curvature
        )
        if check_resolution:
            # order m fits the height no better than order 2 on the same stencil: the stencil sees
            # a kink, noise or detail it does not resolve, and order 2 on the whole stencil is steadier
            s_mid = np.abs(np.where(offd, w_mid, 0.0)).sum(1)
            unres = (choice == order) & (info_hi[:, 3] > resolved * info_mid[:, 3])
            # ... unless the stencil is wider than the curvature radius (a very coarse mesh), where
            # order 2 is no steadier (icosphere 1: |H - 1| 0.47 instead of 0.24)
            curv_mid = np.linalg.norm(info_mid[:, :3] * np.array([1.0, np.sqrt(2.0), 1.0]), axis=1)
            unres &= curv_mid <= _MAX_UNRESOLVED_CURVATURE
            unres &= np.isfinite(w_mid).all(1) & (s_mid <= max_stability)
            choice[unres] = 2
        choice[lonely | (den <= 0)] = -1
        w = np.where((choice == order)[:, None], w_hi, np.where((choice == 2)[:, None], w_lo, w_pos))
        if check_resolution:
            w = np.where(unres[:, None], w_mid, w)
        w = np.where(offd & (choice >= 0)[:, None], w, 0.0) / (eps * eps)[:, None]
        w[~offd] = 0.0
        # the row's own vertex is always in its stencil: the diagonal makes the row sum exactly 0
        w[np.arange(b1 - b0), np.argmax(cols == rb[:, None], axis=1)] = -w.sum(1)
        values[b0:b1, :kb] = w
        level[b0:b1] = choice
        unstable[b0:b1] = ~lonely & ((~stable & (choice < order)) | (s_hi > _RETRY_STABILITY))
        stability[b0:b1] = s_hi
    return {
        "cols": all_cols,
        "vals": values,
        "level": level,
        "radius": radius,
        "reaches": reaches,
        "unstable": unstable,
        "stability": stability,
    }


def _choose(w_hi, w_lo, curv_lo, pts, offd, q, order, adaptive, max_stability, consistency, max_curvature):
    """Per-row level (order, 2 or 0, module docstring), whether the order-m weights were finite
    and stable, and their stability constant (inf where not finite). Weights in units of eps; q = eps2 / eps; curv_lo = |II| (Frobenius) of the order-2 chart."""
    fin_hi = np.isfinite(w_hi).all(1)
    fin_lo = np.isfinite(w_lo).all(1)
    w_hi = np.where(offd, np.nan_to_num(w_hi, nan=0.0, posinf=0.0, neginf=0.0), 0.0)
    w_lo = np.where(offd, np.nan_to_num(w_lo, nan=0.0, posinf=0.0, neginf=0.0), 0.0)
    s_hi = np.abs(w_hi).sum(1)
    s_lo = np.abs(w_lo).sum(1) * q * q
    lx_hi = np.matmul(w_hi[:, None, :], pts)[:, 0]
    lx_lo = np.matmul(w_lo[:, None, :], pts)[:, 0]
    n_lo = np.linalg.norm(lx_lo, axis=1)
    ok_lo = fin_lo & (s_lo <= max_stability) & (n_lo * q <= max_curvature)
    stable = fin_hi & (s_hi <= max_stability)
    if not adaptive:
        ok_hi = fin_hi
        ok_lo = fin_lo
    else:
        ok_hi = stable.copy()
        if order > 2:
            # relative to the curvature norm, not |H|: H ~ 0 on a curved surface (a saddle) must not
            # reject a good order-m row (both in units of 1/eps)
            scale = np.maximum(n_lo, np.nan_to_num(curv_lo))
            ok_hi &= np.linalg.norm(lx_hi - lx_lo, axis=1) <= consistency * (scale + 1e-3)
        ok_hi &= ok_lo | (order > 2)
    s_hi = np.where(fin_hi, s_hi, np.inf)
    return np.where(ok_hi, order, np.where(ok_lo, 2, 0)).astype(np.int8), stable, s_hi
