"""Greedy colouring of sources by distance: sources of one colour can share one solve."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .balls import csr_gather

__all__ = ["colour_sources"]

# Cells per separation: the neighbour search is done per cell, once for all the points of the cell.
_CELLS_PER_SEPARATION = 4


def colour_sources(points: np.ndarray, separation: float) -> np.ndarray:
    """Greedy colouring: two points of one colour are farther apart than ``separation``.

    Points are visited cell by cell (cubic cells of side separation / 4); the candidates of a
    cell (the points of the cells that can hold a point closer than ``separation``) are gathered
    once for all its points, and each point takes the smallest colour that no already coloured
    candidate within ``separation`` has.

    Parameters
    ----------
    points : (S, 3) float64
    separation : float, the distance two points of one colour must exceed

    Returns
    -------
    (S,) int64 colour of every point, 0..C-1 (deterministic)
    """
    n = len(points)
    colours = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return colours
    side = separation / _CELLS_PER_SEPARATION
    cell_of = np.floor((points - points.min(0)) / side).astype(np.int64)
    cells, point_cell = np.unique(cell_of, axis=0, return_inverse=True)
    point_cell = point_cell.ravel()
    members = np.argsort(point_cell, kind="stable")  # points grouped by cell, CSR
    cell_ptr = np.zeros(len(cells) + 1, dtype=np.int64)
    np.cumsum(np.bincount(point_cell, minlength=len(cells)), out=cell_ptr[1:])
    centres = (cells + 0.5) * side
    # Points of cells whose centres are farther apart than separation + sqrt(3) side are farther
    # apart than separation.
    neighbours = cKDTree(centres).query_ball_point(centres, separation + np.sqrt(3.0) * side)
    taken = np.zeros(n + 1, dtype=bool)  # scratch: colours used by a point's neighbours
    for c, nb in enumerate(neighbours):
        cand = members[csr_gather(cell_ptr, np.asarray(nb, dtype=np.int64))]
        for i in members[cell_ptr[c] : cell_ptr[c + 1]]:
            near = cand[colours[cand] >= 0]
            near = near[np.einsum("ij,ij->i", points[near] - points[i], points[near] - points[i]) <= separation**2]
            used = colours[near]
            taken[used] = True
            colours[i] = int(np.argmin(taken))
            taken[used] = False
    return colours
