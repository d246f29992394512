"""Stencils through the surface: the k nearest vertices among those reached through mesh edges.

The neighbour stage of the local-fit operator (:mod:`torch_lbo.fit.rows`): rings grown over the
edge graph (a compiled breadth-first search per row, :mod:`torch_lbo.fit._kernels`), then the k nearest (3-D distance) of the reached vertices whose
normals do not oppose the row's. Sheets close in space but far through the surface are never
coupled, and the stencil follows the local point density.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..mesh.checks import check_arrays, check_rows
from ..mesh.geometry import edge_uses, vertex_normals
from ._kernels import farthest_points, stencil_columns

__all__ = ["SurfaceGraph", "balanced_stencil_arrays", "farthest_point_stencils", "stencil_arrays", "surface_neighbours"]


def _adjacency(n: int, faces: np.ndarray) -> sp.csr_matrix:
    """Edge-graph adjacency with self loops, (V, V) CSR of ones (duplicates summed, then reset)."""
    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0], np.arange(n)])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2], np.arange(n)])
    a = sp.csr_matrix((np.ones(i.size, dtype=np.float32), (i, j)), shape=(n, n))
    a.data[:] = 1.0
    return a


class SurfaceGraph:
    """The per-mesh arrays of the stencil search, computed once and shared by every block of rows.

    ``normals`` (V, 3), ``adjacency`` (the edge graph with self loops, CSR), ``pos32`` and ``nrm32``
    (V, 3) float32 positions (centred) and normals for the selection, ``on_boundary`` (V,) bool,
    ``non_manifold`` (N, 2) the edges of 3 or more triangles and ``non_manifold_uses`` (N,) how many.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None):
        v, f = check_arrays(vertices, faces)
        n = v.shape[0]
        self.n = n
        self.vertices = v
        self.normals = vertex_normals(v, f) if normals is None else np.asarray(normals, dtype=np.float64)
        if self.normals.shape != v.shape:
            raise ValueError(f"normals must have shape {v.shape}, got {self.normals.shape}")
        self.adjacency = _adjacency(n, f)
        # float32 positions (centred) and normals: the candidates' selection only
        self.pos32 = np.ascontiguousarray(v - v.mean(0), dtype=np.float32)
        self.nrm32 = np.ascontiguousarray(self.normals, dtype=np.float32)
        self.stamp = np.full(n, -1, dtype=np.int64)  # the search's workspace (reset after each row)
        edges, uses = edge_uses(f)  # one pass for the boundary and the non-manifold edges
        self.on_boundary = np.zeros(n, dtype=bool)
        self.on_boundary[edges[uses == 1].ravel()] = True
        self.non_manifold, self.non_manifold_uses = edges[uses > 2], uses[uses > 2]


def surface_neighbours(
    vertices: np.ndarray,
    faces: np.ndarray,
    rows: np.ndarray | None,
    k: int,
    *,
    normals: np.ndarray | None = None,
    min_normal_dot: float = 0.0,
    candidate_factor: float = 1.5,
    max_rings: int = 64,
    block: int = 16384,
    graph: SurfaceGraph | None = None,
) -> sp.csr_matrix:
    """Stencils through the surface: the k nearest vertices among those reached through mesh edges.

    For each row, rings are grown over the edge graph (breadth-first, ring by ring) until at least ``ceil(candidate_factor * k)`` vertices are reached, the component is
    exhausted or ``max_rings`` rings were grown; among the reached vertices whose normal satisfies
    ``n_p . n_x > min_normal_dot`` the k nearest in 3-D distance are kept (ties by index). The row's
    own vertex is always kept. A plain 3-D kNN is never used, so sheets that are close in space
    but far through the surface (or of opposing normals) are not coupled.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    rows : (R,) int array or None
        Vertices whose stencils are wanted; None means all, in order.
    k : int
        Stencil size, the row's vertex included (>= 2).
    normals : (V, 3) float array, optional
        Unit vertex normals; default the area-weighted ones of :func:`torch_lbo.mesh.geometry.vertex_normals`.
    min_normal_dot : float
        Reject neighbours p with ``n_p . n_x <= min_normal_dot``; use -2 to keep all.
    candidate_factor : float
        Rings are grown until this many times k vertices are reached (>= 1).
    max_rings : int
        Upper bound on the ring growth.
    block : int
        Rows processed at a time (memory bound).
    graph : SurfaceGraph, optional
        The per-mesh arrays, precomputed (``normals`` is then ignored); built here when None.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (R, V), float64
        Row r holds the stencil of ``rows[r]``: column indices sorted, data the 3-D distance to
        ``vertices[rows[r]]`` (the row's own vertex is an explicitly stored 0.0).
    """
    v, f = check_arrays(vertices, faces)
    n = v.shape[0]
    r = check_rows(rows, n)
    r = np.arange(n, dtype=np.int64) if r is None else r
    if int(k) != k or k < 2:
        raise ValueError(f"k must be an integer >= 2, got {k!r}")
    k = int(k)
    if candidate_factor < 1:
        raise ValueError(f"candidate_factor must be >= 1, got {candidate_factor!r}")
    if block < 1 or max_rings < 1:
        raise ValueError("block and max_rings must be >= 1")
    if graph is None:
        graph = SurfaceGraph(v, f, normals)
    cols, dist = stencil_arrays(graph, r, k, min_normal_dot, candidate_factor, max_rings, block)
    keep = cols < n
    indptr = np.concatenate([[0], np.cumsum(keep.sum(1))]).astype(np.int64)
    return sp.csr_matrix((dist[keep], cols[keep].astype(np.int32), indptr), shape=(r.size, n))


def stencil_arrays(graph, rows, k, min_normal_dot=0.0, candidate_factor=1.5, max_rings=64, block=16384):
    """The stencils of :func:`surface_neighbours` as dense (R, k) arrays: sorted columns (the vertex
    count n in empty slots, which come last) and 3-D distances (inf there)."""
    target = int(np.ceil(candidate_factor * k))
    parts = [
        stencil_columns(graph, rows[b : b + block], target, max_rings, k, min_normal_dot)
        for b in range(0, rows.size, block)
    ]
    if not parts:
        return np.zeros((0, k), dtype=np.int64), np.zeros((0, k))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def farthest_point_stencils(cols, dist, pts, inside, k, n):
    """Of each row's candidates, k chosen by farthest-point sampling from the row's own vertex
    (:func:`torch_lbo.neighbourhoods._kernels.farthest_points`), in the order chosen.

    Parameters
    ----------
    cols, dist : (R, K) candidate columns and distances; pts : (R, K, 3) their offsets from the row's
        vertex; inside : (R, K) bool, the candidates that may be chosen; k : stencil size; n : the
        vertex count (the column of an empty slot)

    Returns
    -------
    columns (R, k) (n in empty slots), distances (R, k) (inf there), the chosen candidates' slots
    (R, k) (0 in empty slots) and the (R, k) mask of filled slots
    """
    slots = farthest_points(pts, inside, k, np.empty((cols.shape[0], k), dtype=np.int64))
    taken = slots >= 0
    slots = np.where(taken, slots, 0)
    out_c = np.where(taken, np.take_along_axis(cols, slots, 1), n)
    out_d = np.where(taken, np.take_along_axis(dist, slots, 1), np.inf)
    return out_c, out_d, slots, taken


def balanced_stencil_arrays(graph, rows, k, min_normal_dot=0.0, pool=8):
    """Stencils of k vertices spread evenly over a neighbourhood of each row: the same dense (R, k)
    arrays as :func:`stencil_arrays` (sorted columns, n and inf in empty slots).

    Of the ``pool * k`` nearest admissible vertices (:func:`stencil_arrays`), k chosen by
    farthest-point sampling from the row's own vertex (:func:`farthest_point_stencils`). Where the
    k nearest vertices lie on one curve (the rings of a latitude-longitude sphere next to its poles,
    10-20x closer to each other than to the next ring) every polynomial fit on them is singular; the
    spread stencil reaches the next rings, at the pool's radius (the larger the pool, the wider the
    stencil and the stronger the anisotropy it evens out).
    """
    n = graph.n
    cols, dist = stencil_arrays(graph, rows, int(np.ceil(pool * k)), min_normal_dot)
    filled = cols < n
    pts = np.where(filled[..., None], graph.vertices[np.where(filled, cols, 0)] - graph.vertices[rows][:, None, :], 0.0)
    out_c, out_d, _, _ = farthest_point_stencils(cols, dist, pts, filled, k, n)
    back = np.argsort(out_c, axis=1, kind="stable")  # sorted columns, empty slots (n) last
    return np.take_along_axis(out_c, back, 1), np.take_along_axis(out_d, back, 1)
