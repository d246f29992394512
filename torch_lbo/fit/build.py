"""The builder of method ``"fit"``: stencil sizes and the memory guard, then the rows' fits."""

from __future__ import annotations

import numpy as np

from ..memory import check_build_memory
from ..methods import BuildOptions, RowWeights
from .parallel import fit_rows
from .rows import SurfaceGraph, default_boundary_order, default_neighbours

__all__ = ["build_fit"]


def build_fit(
    vertices: np.ndarray, faces: np.ndarray, rows: np.ndarray, mass: np.ndarray, options: BuildOptions
) -> RowWeights:
    """The local fit's rows (``mass`` is not used: the fit has its own quadrature).

    Parameters
    ----------
    vertices : (V, 3) float64, faces : (F, 3) int64, checked; rows : (R,) int64
    mass : (V,) float64, the lumped mass A(p)/3
    options : the build's options (``order``, ``workers``, ``progress``, ``max_memory``)
    """
    order = options.order
    # boundary rows get a larger stencil (the next even order): count them for the guard
    graph = SurfaceGraph(vertices, faces)
    n_b = int(graph.on_boundary[rows].sum())
    k_in, k_b = default_neighbours(order), default_neighbours(default_boundary_order(order))
    check_build_memory((len(rows) - n_b) * float(k_in) + n_b * float(k_b), options.max_memory, options.method)
    indptr, cols, vals, level, radius, reaches = fit_rows(
        vertices, faces, rows, order, options.workers, options.progress, graph
    )
    return RowWeights(indptr, cols, vals, radius, np.diff(indptr), reaches, row_order=level)
