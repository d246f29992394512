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
2. Weights :math:`\phi_p = (1 - |p - x|/\varepsilon)^4` (``weight_power``) with :math:`\varepsilon` =
   ``support`` times the distance to the farthest stencil vertex; all lengths are then scaled by
   :math:`\varepsilon`. The fourth power weighs the nearest vertices more than the square did:
   measured, max error of H on a jittered 10,242 sphere 8.6e-6 -> 4.6e-6, and on the paper's F4 at
   Table 1 level 1 (a bump 3 spacings wide) 0.319 -> 0.126.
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
  that lie on a few lines (1-to-4 refined meshes). Both bounds are 10x larger on the one-sided
  boundary rows of order 6, whose typical S is 30-150x the interior's;
* the order-m and order-2 (below) mean-curvature vectors of the row (the weights applied to the
  coordinates) agree: :math:`|L_m x - L_2 x| \le` ``consistency``
  :math:`(\max(|L_2 x|, |II_2|) + 10^{-3}/\varepsilon)`, with :math:`|II_2|` the Frobenius norm of
  the order-2 chart's Hessian (the curvature norm: a saddle with H = 0 is still curved). On a
  resolved surface their difference is the order-2 truncation error, far below this; on a crease,
  a corner or a feature of the stencil's size the fits disagree and order m is not trusted;
* order m resolves the surface: the weighted RMS residual of its height fit is at most
  ``resolved`` (0.3) times that of an order-2 height fit on the same stencil and weights (from the
  same factorisation). On a smooth, resolved surface order m fits 70-3000x better (measured with
  the fourth-power weights: residual ratio <= 0.015 on an ellipsoid, 2e-3 on jittered and 1e-3 on
  random-point spheres); where the stencil sees a kink (chord midpoints: a polyhedron), noise or
  detail it does not resolve, it does not (ratio 0.25-0.9), and an order-2 fit on the whole
  stencil with the smoother weights :math:`(1 - d/\varepsilon)^2` is used instead (level 2): it
  amplifies what is not resolved far less (median change of H at the old vertices under a
  chord-midpoint refinement of an ellipsoid: 1.05 -> 0.036; with the fit's own weights 0.9).
  Not where the stencil is wider than the curvature radius (:math:`\varepsilon |II_2| > 2`).

Otherwise the order-2 weights (same frame and coordinates; fit on the 14 nearest vertices of the
stencil with their own support radius :math:`\varepsilon_2`) are used if finite,
:math:`S \le` ``max_stability`` and :math:`\varepsilon_2 |L_2 x| \le` ``max_curvature``; otherwise
(truly degenerate rows only) a
positive fallback :math:`w_p = c\,\phi_p` with c such that the row maps :math:`u^2 + v^2` to 4
(level 0). Rows without any neighbour are zero (level -1).

Rows that end at order 2 (consistency or resolution test failed) are then refitted at the
surface's curvature scale (:mod:`torch_lbo.fit.scale`, ``curvature_scale``): the radius R* where
R |II(R)| = 1, on k farthest-spread vertices within it, at order m where that passes both tests
there, else order 2. A fit at the mesh's own spacing measures the triangulation there (the cones
of a polyhedron, noise); R* is a length of the surface, so a retriangulation of an under-resolved
scan agrees with itself (the bunny of ``tests/data``: median change of H 0.43 -> 0.15-0.19, eq.
(14) 0.20-0.28). Resolved meshes have no such rows.
"""

from __future__ import annotations

import numpy as np

from ..mesh.checks import check_arrays, check_rows
from ..mesh.geometry import monomial_exponents
from ..neighbourhoods.surface import SurfaceGraph, surface_neighbours
from .group import _DEFAULT_K, default_neighbours, fit_group

__all__ = [
    "SurfaceGraph",
    "default_boundary_order",
    "default_neighbours",
    "fit_operator",
    "surface_neighbours",
]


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
    max_stability: float = 1e4,
    consistency: float = 0.5,
    max_curvature: float = 8.0,
    resolved: float = 0.3,
    curvature_scale: float = 1.0,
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
        part = fit_group(v, graph, r[pos], m, kg, opts, one_sided)
        retry = np.flatnonzero(part["unstable"])
        kr = min(max(k_retry, int(np.ceil(1.25 * kg))), 2 * k) if k_retry else 0  # at most 2x the interior's
        if retry.size and kr:
            # ill-conditioned stencil (e.g. on a few lines): refit once on more neighbours
            again = fit_group(v, graph, r[pos[retry]], m, kr, opts, one_sided)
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
