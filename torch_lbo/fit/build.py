"""The builder of method ``"fit"``: stencil sizes and the memory guard, then the rows' fits."""

from __future__ import annotations

import inspect
import warnings

import numpy as np

from ..memory import check_build_memory
from ..methods import BuildOptions, RowWeights, user_stacklevel
from ..neighbourhoods import _kernels as stencil_kernels
from . import _kernels, _qr, scale
from .group import _ONE_SIDED_STABILITY
from .min_radius import check_min_radius, refit_at_radius
from .parallel import fit_rows
from .referee import referee_rows
from .rows import MAX_STABILITY, SurfaceGraph, default_boundary_order, default_neighbours, fit_operator

# the fit's own defaults (one home: fit_operator's signature), for the rows refitted at min_radius
_FIT_DEFAULTS = {
    name: p.default for name, p in inspect.signature(fit_operator).parameters.items() if p.default is not p.empty
}

__all__ = ["build_fit", "kernel_compilations"]


def _warn_non_manifold(edges: np.ndarray, uses: np.ndarray) -> None:
    """Say what the fit does at edges of 3 or more triangles (it accepts them)."""
    warnings.warn(
        f"`faces` has {len(edges)} non-manifold edge(s) shared by 3 or more triangles (first: edge "
        f"{edges[0].tolist()}, {int(uses[0])} triangles): method='fit' builds them, but a row at one of their "
        f"{len(np.unique(edges))} vertices fits one surface through every sheet that meets there, so its value is "
        "no sheet's Laplacian (linear functions are not mapped to 0 there; op.row_order shows the fallback); "
        "the other rows see their own sheet. Split or remove the extra sheets for values there",
        UserWarning,
        stacklevel=user_stacklevel(),
    )


def build_fit(
    vertices: np.ndarray, faces: np.ndarray, rows: np.ndarray, mass: np.ndarray, options: BuildOptions
) -> RowWeights:
    """The local fit's rows (``mass`` is not used: the fit has its own quadrature).

    Parameters
    ----------
    vertices : (V, 3) float64, faces : (F, 3) int64, checked; rows : (R,) int64
    mass : (V,) float64, the lumped mass A(p)/3
    options : the build's options (``order``, ``referee``, ``min_radius``, ``workers``, ``progress``,
        ``max_memory``)
    """
    order = options.order
    rho = None if options.min_radius is None else check_min_radius(options.min_radius, options.referee)
    # boundary rows get a larger stencil (the next even order): count them for the guard
    graph = SurfaceGraph(vertices, faces)
    if len(graph.non_manifold):
        _warn_non_manifold(graph.non_manifold, graph.non_manifold_uses)
    n_b = int(graph.on_boundary[rows].sum())
    k_in, k_b = default_neighbours(order), default_neighbours(default_boundary_order(order))
    check_build_memory((len(rows) - n_b) * float(k_in) + n_b * float(k_b), options.max_memory, options.method)
    indptr, cols, vals, level, radius, reaches, reason = fit_rows(
        vertices, faces, rows, order, options.workers, options.progress, graph
    )
    if rho is not None:
        b_order = default_boundary_order(order)

        def k_of(boundary):
            if boundary:
                return b_order, default_neighbours(b_order), MAX_STABILITY * _ONE_SIDED_STABILITY
            return order, default_neighbours(order), MAX_STABILITY

        fit_options = {name: _FIT_DEFAULTS[name] for name in ("support", "min_normal_dot", "consistency", "resolved")}
        indptr, cols, vals = refit_at_radius(
            vertices, graph, rows, indptr, cols, vals, level, reason, radius, reaches, rho, k_of, fit_options,
            options.progress,
        )  # fmt: skip
    elif options.referee is not False:

        def refit(sub, m):
            # the referee is the order-m fit at the row's own scale: rows that fail it are not
            # used, so their curvature-scale refit (most of the cost on coarse anisotropic meshes)
            # is skipped
            return fit_rows(vertices, faces, sub, m, options.workers, options.progress, graph, curvature_scale=0.0)

        referee_rows(vertices, faces, rows, indptr, cols, vals, level, reason, reaches, radius, order, refit, graph)
    return RowWeights(indptr, cols, vals, radius, np.diff(indptr), reaches, row_order=level, row_fallback=reason)


def kernel_compilations() -> int:
    """How many of the local fit's numba kernels (the fits, the referee's QR residuals, the stencil
    search and farthest-point sampling) this process compiled rather than loaded from numba's on-disk cache; the CLI's demo
    says "compiled" only when this is above 0."""
    total = 0
    for module in (_kernels, _qr, scale, stencil_kernels):
        for obj in vars(module).values():
            stats = getattr(obj, "stats", None)  # a numba dispatcher's compile statistics
            total += sum(getattr(stats, "cache_misses", {}).values())
    return total
