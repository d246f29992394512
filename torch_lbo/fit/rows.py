r"""The local-fit (GMLS) rows: stencils, per-row order choice, retries, boundary rows.

Generalised moving least squares on the surface (Liang & Zhao, SIAM J. Sci. Comput. 35 (2013);
Gross, Trask, Kuberry & Atzberger, J. Comput. Phys. 409 (2020)). For each row x: the k nearest
vertices through the surface (:mod:`torch_lbo.neighbourhoods`), weights (1 - d/eps)^4, a local
frame, one weighted least-squares fit of the height and of the data in the monomials of degree
<= m, and the row's weights w = a^T B / eps^2 from the Laplace-Beltrami functional a of the graph
z = h(u, v). The diagonal is minus the off-diagonal sum (constants map to 0). Sign convention:
Delta = div grad, so L x = 2 H n.

Why each row may end at a lower order (``row_order``: m, 6 on boundary rows, 2, 0 for the
positive fallback, -1 for rows without neighbours): each fit is accepted only if it is stable,
agrees with the order-2 fit, and resolves the surface; unresolved rows are refitted at the
surface's curvature scale (:mod:`torch_lbo.fit.scale`). Each row also records why (``reasons=True``:
the codes of :mod:`torch_lbo.fit.reasons`). The formulas, the tests' thresholds and their
measurements: docs/local-fit.md, "The method, step by step".
"""

from __future__ import annotations

import numpy as np

from ..mesh.checks import check_arrays, check_rows
from ..mesh.geometry import monomial_exponents
from ..neighbourhoods.surface import SurfaceGraph, surface_neighbours
from .group import _DEFAULT_K, default_neighbours, fit_group
from .reasons import CURVATURE_SCALE, LONELY, ORDER2_UNSTABLE, REASON_MASK, UNSTABLE

__all__ = [
    "BALANCED_POOLS",
    "MAX_STABILITY",
    "RESOLVED",
    "SurfaceGraph",
    "default_boundary_order",
    "default_neighbours",
    "fit_operator",
    "surface_neighbours",
]


#: default stability bound of the order choice (sum |w| of a row's off-diagonal weights, in units
#: of eps^-2; typical rows 40-110): :func:`fit_operator`'s ``max_stability``, also the gradient's
MAX_STABILITY = 1e4
#: default resolution ratio (order m must fit the height this much better than order 2):
#: :func:`fit_operator`'s ``resolved``, also the gradient's
RESOLVED = 0.3


#: the pools (in units of k) of the balanced refits of rows still unstable after the retry: the
#: wide 8k evens out a latitude-longitude sphere's 10-20x anisotropy (max |H - 1| 2.9e-5 at 2,522
#: vertices against 1.4e-4 with 2k, 4k, 8k; docs/local-fit.md), 16k an open tube's rim
BALANCED_POOLS = (8, 16)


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
    weight_power: float = 4.0,
    min_normal_dot: float = 0.0,
    adaptive: bool = True,
    max_stability: float = MAX_STABILITY,
    consistency: float = 0.5,
    max_curvature: float = 8.0,
    resolved: float = RESOLVED,
    curvature_scale: float = 1.0,
    block: int = 4096,
    graph: SurfaceGraph | None = None,
    stencil_info: bool = False,
    reasons: bool = False,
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
        ``ceil(1.25 k)`` (boundary rows: 1.25 times theirs), never more than ``2 k``. Rows that still
        end below order m as unstable are refitted once more on k vertices spread over the directions
        around the row, among their 8k, then 16k nearest (:data:`BALANCED_POOLS`,
        :func:`torch_lbo.neighbourhoods.surface.balanced_stencil_arrays`: where the nearest vertices
        lie on one curve), kept where that ends at a higher order, or at the same order without the
        curvature scale's wide stencil. 0 disables both.
    support : float
        Weight support radius in units of the farthest stencil distance (> 1).
    weight_power : float
        Exponent of the fit weights :math:`(1 - d/\varepsilon)^{p}` (> 0; 4: measured more accurate
        than 2 on every sphere and on 26 of the 30 Table 1 cells, module docstring).
    min_normal_dot : float
        Stencil vertices whose normal has a dot product <= this with the row's are discarded.
    adaptive : bool
        Apply the a-posteriori order choice (module docstring); False keeps order m in every row
        whose weights are finite (the fallback then only replaces non-finite rows).
    max_stability, consistency, max_curvature, resolved : float
        Thresholds of the order choice (module docstring); ``resolved=0`` disables the
        resolution test.
    curvature_scale : float
        The rows that fail the resolution test are fitted (order 2) at the radius R* where
        R |II(R)| equals this, a length of the surface and not of the mesh
        (:mod:`torch_lbo.fit.scale`); 0 keeps them on their k-nearest stencil.
    block : int
        Rows per batch of small solves (peak memory about ``block * k * N * 60`` bytes).
    graph : SurfaceGraph, optional
        The mesh's normals, edge graph and boundary, precomputed once for many calls on row subsets.
    stencil_info : bool
        Also return, per row, the stencil radius (largest 3-D distance) and whether the stencil
        holds a boundary vertex.
    reasons : bool
        Also return, last, why each row ended at its level (:mod:`torch_lbo.fit.reasons`).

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
    reason : (R,) int8
        Only with ``reasons=True``: the codes of :data:`torch_lbo.fit.reasons.REASONS`, plus
        :data:`~torch_lbo.fit.reasons.CURVATURE_SCALE` on rows refitted at the curvature scale.
    """
    v, f = check_arrays(vertices, faces)
    r = check_rows(rows, v.shape[0])
    r = np.arange(v.shape[0], dtype=np.int64) if r is None else r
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
    if not weight_power > 0:
        raise ValueError(f"weight_power must be > 0, got {weight_power!r}")
    if not 0 <= resolved <= 1:
        raise ValueError(f"resolved must be in [0, 1], got {resolved!r}")
    if not curvature_scale >= 0:
        raise ValueError(f"curvature_scale must be >= 0, got {curvature_scale!r}")
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block!r}")
    if graph is None:
        graph = SurfaceGraph(v, f)
    opts = (
        support,
        weight_power,
        min_normal_dot,
        adaptive,
        max_stability,
        consistency,
        max_curvature,
        resolved,
        block,
        curvature_scale,
    )
    # groups of rows with one (order, k) each: interior rows, then boundary rows (one-sided)
    on_b = graph.on_boundary[r]
    groups = [(np.flatnonzero(~on_b), order, k), (np.flatnonzero(on_b), boundary_order, kb)]
    if boundary_order == order:
        groups = [(np.arange(r.size), order, k)]
    parts = []
    for pos, m, kg in groups:
        if pos.size == 0:
            continue
        one_sided = m != order
        part = fit_group(v, graph, r[pos], m, kg, opts, one_sided) | {"pos": pos}
        retry = np.flatnonzero(part["unstable"])
        kr = min(max(k_retry, int(np.ceil(1.25 * kg))), 2 * k) if k_retry else 0  # at most 2x the interior's
        if retry.size and kr:
            # ill-conditioned stencil (e.g. on a few lines): refit once on more neighbours
            again = fit_group(v, graph, r[pos[retry]], m, kr, opts, one_sided)
            # kept if order m now passes and is better conditioned (or the first fit had failed)
            took = (again["level"] == m) & (
                (part["level"][retry] < m) | (again["stability"] < part["stability"][retry])
            )
            part, new = _replace(part, retry, again, took)
            parts.append(new)
        # still unstable at order m (k nearest on one curve, where every order's fit is singular:
        # the rings next to a latitude-longitude sphere's poles): refitted on k vertices spread
        # over 8, then 16 times as many nearest (wider, for stronger anisotropy), each kept where
        # it ends at a higher order, or at the same order on this local stencil instead of the
        # curvature scale's wide one (which is for surfaces the mesh does not resolve)
        for pool in BALANCED_POOLS if k_retry else ():
            code = part["reason"] & REASON_MASK
            scaled = (part["reason"] & CURVATURE_SCALE) > 0
            lost = np.flatnonzero(((part["level"] < m) | scaled) & ((code == UNSTABLE) | (code == ORDER2_UNSTABLE)))
            if lost.size == 0:
                break
            again = fit_group(v, graph, r[part["pos"][lost]], m, kg, opts, one_sided, balanced=pool)
            before, after = part["level"][lost], again["level"]
            local = (again["reason"] & CURVATURE_SCALE) == 0
            part, new = _replace(part, lost, again, (after > before) | ((after == before) & scaled[lost] & local))
            parts.append(new)
        parts.append(part)
    out = _merge(parts, r.size, v.shape[0])
    return (out[:6] if stencil_info else out[:4]) + ((out[6],) if reasons else ())


def _check_order(order, name):
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order not in _DEFAULT_K:
        raise ValueError(f"{name} must be an integer in 2..6, got {order!r}")
    return int(order)


def _check_neighbours(k, order, name):
    need = int(np.ceil(1.5 * monomial_exponents(order).shape[0]))
    if isinstance(k, bool) or int(k) != k or k < need:
        raise ValueError(f"{name} must be an integer >= {need} for order {order}, got {k!r}")
    return int(k)


def _replace(part, idx, again, took):
    """``part`` without its rows ``idx[took]``, and those rows from the refit ``again`` (of the rows
    ``idx``) as a part of their own (with their positions ``pos``)."""
    new = {key: val[took] for key, val in again.items()} | {"pos": part["pos"][idx[took]]}
    keep = np.ones(part["pos"].size, dtype=bool)
    keep[idx[took]] = False
    return {key: val[keep] for key, val in part.items()}, new


def _merge(parts, nrows, n):
    """CSR (indptr, indices int32, values, level, radius, reaches, reason) of the row groups ``parts``
    (each with its row positions ``pos`` and dense (rows, k) ``cols`` / ``vals``), in row order."""
    width = max([p["cols"].shape[1] for p in parts], default=1)
    cols = np.full((nrows, width), n, dtype=np.int64)
    vals = np.zeros((nrows, width))
    level = np.full(nrows, -1, dtype=np.int8)
    reason = np.full(nrows, LONELY, dtype=np.int8)
    radius = np.zeros(nrows)
    reaches = np.zeros(nrows, dtype=bool)
    for p in parts:
        kg = p["cols"].shape[1]
        cols[p["pos"], :kg] = p["cols"]
        vals[p["pos"], :kg] = p["vals"]
        level[p["pos"]] = p["level"]
        reason[p["pos"]] = p["reason"]
        radius[p["pos"]] = p["radius"]
        reaches[p["pos"]] = p["reaches"]
    keep = cols < n  # empty slots come last in every row, columns sorted before them
    indptr = np.zeros(nrows + 1, dtype=np.int64)
    np.cumsum(keep.sum(1), out=indptr[1:])
    return indptr, cols[keep].astype(np.int32), vals[keep], level, radius, reaches, reason
