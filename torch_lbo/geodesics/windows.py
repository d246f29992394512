"""Exact truncated geodesic balls by window propagation (Chen & Han, with ICH's filters), compiled.

For every source x and radius r_x this computes the ball {p : d(p, x) <= r_x} with the *exact*
polyhedral geodesic distances (those of MMP / pygeodesic, to rounding), on the whole mesh:

* Chen & Han ("Shortest paths on a polyhedron", 1990): a *window* is an interval of an edge
  through which the straight lines from one image source I (the source, or a pseudo-source
  vertex, unfolded into the plane of the next face) enter that face, with sigma the length of
  the path to I. Propagating a window through its face gives the far corner c the candidate
  sigma + |I c| when the line from I through c crosses the interval, and at most two child
  windows on the other two edges (left and right of that line). A vertex where shortest paths
  can bend (a saddle, angle sum > 2 pi; a boundary or non-manifold vertex) becomes a
  pseudo-source once its distance is known: windows over the far edges of all its faces.
* the windows are processed in the order of their nearest point (a binary heap), so the
  propagation stops at r_x: every vertex with d <= r_x has all its candidates by then. The
  distance of a vertex never depends on the order, only the work does.
* Xin & Wang's filters ("Improving Chen and Han's algorithm on the discrete geodesic problem",
  ACM TOG 28(4), 2009), in a provable form: a window is dropped when a path through one of its
  face's corners is shorter on all of its interval; and *one angle, one split*: the lines of a
  window that cross the best path found so far from the same edge to the far corner are cut
  off (they are longer than that path where they cross it).

Cost: several times DGPC's per row (many windows per ball), used only for the rows DGPC may get
wrong (docs/geodesics-dgpc.md).

Rows are independent, each computed by one thread from clean scratch: bitwise the same for any
number of threads. Components never mix (windows only cross edges of faces). Degenerate faces
(zero area) are crossed as segments; zero-length edges carry no windows.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..memory import available_memory
from ._dgpc_fans import _fan_angles
from ._window_kernels import H_LEN, balls_block, balls_block_serial, fill_records
from .ball_common import ThreadCount, check_ball_inputs, face_geometry, worker_count
from .ball_common import ball_capacity as _capacity

__all__ = ["exact_geodesic_matrix", "exact_truncated_balls", "window_mesh"]

# Angle sum above which an interior vertex is a saddle (a pseudo-source): 2 pi plus the
# rounding of the angle sums (up to 9e-13 measured on a flat random Delaunay disc, 1e-15 on
# grids), so flat regions have none. A saddle below it leaves a gap of at most 1e-12 of the
# distance between the windows of its two sides, inside the kernel's angular tolerance 1e-10.
# 1e-9 was too much: the nearly flat corners of the paper's F5 at mesh 4 have saddles of
# 6e-11 - 1e-10 rad whose gaps lie exactly on the grid diagonal, whose vertices went unreached.
_SADDLE_MARGIN = 1e-12
# Windows of one ball of m vertices: ~0.41-0.44 m^1.5 measured (ellipsoid, m = 112 .. 1,285,
# the steep graph alike), taken as 0.6 m^1.5; bytes per window: 64 (record and heap entry),
# twice that while the arrays grow by doubling.
_WINDOWS_PER_BALL = 0.6
_WINDOW_BYTES = 128
# Sources per KD-tree query of :func:`saddle_rows`
_SADDLE_CHUNK = 4096
# Rows per slab (entries per slab bounded as in dgpc)
_SLAB_ENTRIES = 1 << 21


def window_mesh(vertices: np.ndarray, faces: np.ndarray):
    """The kernel's mesh tuple: halfedge records, twins (CSR), vertex -> far halfedges, pseudo flags.

    Parameters
    ----------
    vertices : (V, 3) float64 ndarray
    faces : (F, 3) int64 ndarray

    Returns
    -------
    tuple
        ``(rec (3F, 8) float64, tw_ptr (3F+1,) int64, tw_idx int64, vo_ptr (V+1,) int64,
        vo_he (3F,) int64, pseudo (V,) bool)``; see :mod:`._window_kernels`.
    """
    nv, nf = len(vertices), len(faces)
    start = faces.ravel()
    end = np.roll(faces, -1, axis=1).ravel()
    # twins: the halfedges of the other faces on the same (undirected) edge
    key = np.minimum(start, end) * max(nv, 1) + np.maximum(start, end)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    first = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if len(ks) else np.zeros(0, np.int64)
    size = np.diff(np.r_[first, len(ks)])
    group_size = np.repeat(size, size)
    twin_count = np.empty(3 * nf, dtype=np.int64)
    twin_count[order] = group_size - 1
    tw_ptr = np.zeros(3 * nf + 1, dtype=np.int64)
    np.cumsum(twin_count, out=tw_ptr[1:])
    # every halfedge lists the others of its group, in sorted order
    grp_start = np.repeat(first, size)
    pos_in = np.arange(len(order)) - grp_start
    tw_idx = np.empty(int(tw_ptr[-1]), dtype=np.int64)
    for off in range(1, int(size.max()) if len(size) else 1):
        sel = off < group_size
        other = order[grp_start[sel] + (pos_in[sel] + off) % group_size[sel]]
        tw_idx[tw_ptr[order[sel]] + off - 1] = other
    twin_first = np.where(twin_count >= 1, tw_idx[np.minimum(tw_ptr[:-1], max(len(tw_idx) - 1, 0))], -1)
    rec = np.empty((3 * nf, 8))
    fill_records(faces, vertices, twin_count, twin_first if len(tw_idx) else np.full(3 * nf, -1), rec)
    # vertex -> the halfedges opposite it (the far edge of each of its faces)
    far = np.roll(faces, 1, axis=1).ravel()  # corner i + 2 of halfedge i
    vo_he = np.argsort(far, kind="stable").astype(np.int64)
    vo_ptr = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(np.bincount(far, minlength=nv), out=vo_ptr[1:])
    # fan angles of every corner's two edges and each vertex's angle sum: > 0 for a closed fan,
    # -1 open (a boundary vertex), 0 not one chain of faces (non-manifold); (vo_ptr counts the
    # faces of every vertex: it points into the corners grouped by vertex too)
    face_len = rec[:, H_LEN].reshape(nf, 3)[:, [1, 2, 0]]  # opposite corners 0, 1, 2
    phi = np.zeros((nf, 3, 2))
    fan_total = np.zeros(nv)
    _fan_angles(faces, np.ascontiguousarray(face_len), vo_ptr, np.argsort(start, kind="stable"), phi, fan_total)
    # pseudo-sources: saddles, boundary and non-manifold vertices
    pseudo = (fan_total <= 0.0) | (fan_total > 2.0 * np.pi + _SADDLE_MARGIN)
    return rec, tw_ptr, tw_idx, vo_ptr, vo_he, pseudo, phi, fan_total


def balls_for_rows(mesh, nv, sources, radii, rows, cap, *, workers=1, fork_safe=False):
    """The exact balls of ``sources[rows]`` (internal: mesh from :func:`window_mesh`) as lists.

    Returns (indices list of (m,) int32, distances list of (m,) float64), in the order of
    ``rows``. Raises ``MemoryError`` before any work when the windows of balls of ``cap``
    vertices would not fit in the available memory (see :data:`_WINDOWS_PER_BALL`).
    """
    need = workers * _WINDOW_BYTES * _WINDOWS_PER_BALL * float(cap) ** 1.5
    if need > available_memory():
        raise MemoryError(
            f"exact window propagation for balls of ~{cap} vertices needs ~{need / 2**30:.1f} GiB of windows "
            f"({workers} thread(s)), more than the {available_memory() / 2**30:.1f} GiB available: use smaller "
            "radii, fewer threads, or truncated_balls(..., exact_saddle_rows=False) (DGPC alone)"
        )
    scratch = (
        np.full((workers, nv), np.inf),
        np.zeros((workers, nv), dtype=np.bool_),
        np.full((workers, nv), -1, dtype=np.int64),
        np.zeros((workers, nv)),
        np.zeros((workers, nv)),
        np.zeros((workers, nv), dtype=np.int64),
    )
    block = balls_block_serial if fork_safe else balls_block
    idx_out, d_out = [], []
    start = 0
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    while start < len(rows):
        stop = min(len(rows), start + max(4 * workers, _SLAB_ENTRIES // cap))
        part = rows[start:stop]
        out_idx = np.empty(len(part) * cap, dtype=np.int64)
        out_d = np.empty(len(part) * cap)
        sizes = np.zeros(len(part), dtype=np.int64)
        block(mesh, sources, radii, part, cap, scratch, out_idx, out_d, sizes)
        over = np.flatnonzero(sizes > cap)
        if len(over):
            big = int(sizes[over].max())
            o_idx = np.empty(len(over) * big, dtype=np.int64)
            o_d = np.empty(len(over) * big)
            o_sizes = np.zeros(len(over), dtype=np.int64)
            block(mesh, sources, radii, part[over], big, scratch, o_idx, o_d, o_sizes)
        for q, m in enumerate(sizes):
            if m <= cap:
                lo, src_i, src_d = q * cap, out_idx, out_d
            else:
                r = int(np.searchsorted(over, q))
                lo, src_i, src_d = r * big, o_idx, o_d
            idx_out.append(src_i[lo : lo + m].astype(np.int32))
            d_out.append(src_d[lo : lo + m].copy())
        if len(over):
            cap = max(cap, big)
        start = stop
    return idx_out, d_out


def exact_truncated_balls(vertices, faces, sources, radii, *, threads=None, fork_safe=False):
    """Exact truncated geodesic balls {p : d(p, x) <= r_x} of every source x, as CSR.

    Parameters and returns as :func:`torch_lbo.geodesics.dgpc.truncated_balls` (same checks, same
    CSR layout: source included at distance exactly 0, indices sorted per row); the distances
    are the exact polyhedral geodesic distances (to rounding, ~1e-12 of an edge).
    """
    vertices, faces, sources, radii = check_ball_inputs(vertices, faces, sources, radii)
    workers = worker_count(threads, fork_safe)
    nv, ns = len(vertices), len(sources)
    indptr = np.zeros(ns + 1, dtype=np.int64)
    if ns == 0:
        return indptr, np.zeros(0, np.int32), np.zeros(0)
    mesh = window_mesh(vertices, faces)
    cap = max(1, _capacity(vertices, face_geometry(vertices, faces)[1], float(radii.max())))
    with ThreadCount(threads, fork_safe):
        idx, dist = balls_for_rows(mesh, nv, sources, radii, np.arange(ns), cap, workers=workers, fork_safe=fork_safe)
    np.cumsum([len(x) for x in idx], out=indptr[1:])
    return indptr, np.concatenate(idx), np.concatenate(dist)


def exact_geodesic_matrix(vertices, faces, radius, *, sources=None, threads=None):
    """Exact truncated geodesic distances as a scipy CSR (S, V) matrix.

    As :func:`torch_lbo.geodesics.dgpc.geodesic_distance_matrix` (diagonal stored as explicit
    zeros), with the distances of :func:`exact_truncated_balls`.
    """
    vertices = np.asarray(vertices)
    if sources is None:
        sources = np.arange(vertices.shape[0] if vertices.ndim == 2 else 0, dtype=np.int64)
    indptr, indices, distances = exact_truncated_balls(vertices, faces, sources, radius, threads=threads)
    return sp.csr_matrix((distances, indices, indptr), shape=(len(indptr) - 1, vertices.shape[0]))


#: Bound, in mean edge lengths h, on the error that saddles may cause a DGPC row: rows with
#: r * (sum of the positive angle excesses of the vertices within r) > SADDLE_BOUND * h are
#: computed exactly instead by :func:`torch_lbo.geodesics.dgpc.truncated_balls` (:func:`saddle_rows`). A saddle of excess e
#: turns the images of the source on its two sides by e, so one source per vertex is off by up
#: to ~e r behind it, and the turns add up. Measured on the steep graph (docs/geodesics-dgpc.md):
#: DGPC errors up to 0.033 h, 0.02 h already where r * sum e is 0.01-0.1 h; rows without any
#: saddle (convex bump tops) up to 0.012 h; the spheres have no saddle at all.
SADDLE_BOUND = 0.002


def saddle_rows(vertices, sources, radii, excess, h):
    """The rows whose saddles may put DGPC off by more than :data:`SADDLE_BOUND` h.

    The bound of a row is r times the sum of the positive angle excesses of the vertices within
    *Euclidean* distance r of its source: a superset of its geodesic ball, so a row left out is
    certainly within the bound (a row taken may be one whose geodesic ball has fewer saddles).

    Parameters
    ----------
    vertices : (V, 3) float64
    sources : (S,) int64
    radii : (S,) float64
    excess : (V,) float64
        Angle sum minus 2 pi of every vertex (0 where undefined; only the positive part counts).
    h : float
        Mean edge length.

    Returns
    -------
    (R,) int64, increasing
    """
    saddle = np.flatnonzero(excess > 0.0)
    if not len(saddle) or not len(sources):
        return np.zeros(0, dtype=np.int64)
    tree, weight = cKDTree(vertices[saddle]), excess[saddle]
    bound = np.empty(len(sources))
    # in chunks: the neighbour lists are Python lists (a scan has saddles everywhere)
    for lo in range(0, len(sources), _SADDLE_CHUNK):
        part = slice(lo, lo + _SADDLE_CHUNK)
        near = tree.query_ball_point(vertices[sources[part]], radii[part], return_sorted=False)
        counts = np.fromiter((len(x) for x in near), dtype=np.int64, count=len(near))
        flat = np.fromiter((i for x in near for i in x), dtype=np.int64, count=int(counts.sum()))
        total = np.r_[0.0, np.cumsum(weight[flat])]
        ends = np.cumsum(counts)
        bound[part] = radii[part] * (total[ends] - total[ends - counts])
    return np.flatnonzero(bound > SADDLE_BOUND * h).astype(np.int64)


def merge_rows(ns, rows_a, csr_a, rows_b, idx_b, dist_b):
    """One CSR of ``ns`` rows from the rows ``rows_a`` (a CSR) and ``rows_b`` (lists), in row order."""
    csr_b = (np.r_[0, np.cumsum([len(x) for x in idx_b])].astype(np.int64),) + tuple(
        np.concatenate(x) if len(x) else np.zeros(0) for x in (idx_b, dist_b)
    )
    sizes = np.zeros(ns, dtype=np.int64)
    for rows, (ptr, _, _) in ((rows_a, csr_a), (rows_b, csr_b)):
        sizes[rows] = np.diff(ptr)
    indptr = np.zeros(ns + 1, dtype=np.int64)
    np.cumsum(sizes, out=indptr[1:])
    indices = np.empty(int(indptr[-1]), dtype=np.int32)
    distances = np.empty(len(indices))
    for rows, (ptr, ind, dist) in ((rows_a, csr_a), (rows_b, csr_b)):
        # entry j of row i goes to indptr[rows[i]] + j
        at = np.repeat(indptr[rows] - ptr[:-1], sizes[rows]) + np.arange(int(ptr[-1]))
        indices[at], distances[at] = ind, dist
    return indptr, indices, distances
