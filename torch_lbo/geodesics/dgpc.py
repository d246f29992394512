"""Truncated geodesic balls by DGPC-style propagation (Melvaer & Reimers, CGF 31(8), 2012), compiled with Numba.

For every source x and radius r_x, the ball {p : d(p, x) <= r_x} with its distances: an indexed
binary heap of tentative distances; the one ring at exact edge lengths; each finalised vertex
updates the far corner of its triangles by trilateration of the unfolded virtual source (a
Dijkstra update is always a candidate too); label correcting (a popped vertex whose distance
drops by a relative 1e-6 is queued again); the propagation runs to r_x + the longest edge;
pseudo-sources at reflex boundary corners; carried virtual sources (fan angles,
:mod:`._dgpc_fans`) that keep trilaterations across a ridge from running short; point-source
windows behind saddles. Rows whose saddles may put it off by more than 0.002 h are recomputed
exactly (:mod:`.windows`).

The propagation moves across faces only, so it never leaves the source's component, crosses
non-manifold edges onto every sheet and handles boundaries and degenerate faces; each row runs
on one thread, so the result is bitwise identical for any number of threads. The steps, their
reasons and the measured errors: docs/geodesics-dgpc.md, "The propagation, step by step".
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ._dgpc_fans import _fill_wedges, fan_columns
from ._dgpc_kernels import _balls_block, _balls_block_serial, _compact
from .ball_common import ThreadCount, worker_count
from .ball_common import ball_capacity as _capacity_guess
from .ball_common import check_ball_inputs as _check_inputs
from .ball_common import face_geometry as _face_geometry
from .windows import balls_for_rows, merge_rows, saddle_rows, window_mesh

__all__ = ["geodesic_distance_matrix", "truncated_balls"]

# The propagation goes on to r + _MARGIN_EDGES * (mean edge): a vertex k just inside r gets
# its trilateration update from a triangle (i, j, k) whose corner j may lie beyond r; without
# the margin, the vertices near the rim of the ball fall back to Dijkstra updates.
# One mean edge rather than one longest edge: same max errors on the benchmark meshes,
# 5% (ellipsoid) to 1.5x (random-point sphere, long hull edges) faster.
_MARGIN_EDGES = 1.0

# Entries of the per-block output slab (rows x capacity); 12 bytes each.
_SLAB_ENTRIES = 1 << 21


# --------------------------------------------------------------------------------------------
# Python API
# --------------------------------------------------------------------------------------------


def _wedges(faces: np.ndarray, face_len: np.ndarray, face_2a: np.ndarray, nv: int):
    """Per-vertex wedges as CSR: (w_ptr (V+1,) int64, w_bc (3F, 2) int32, w_geo (3F, 8) float64, order).

    Wedge e of vertex a is one incident triangle (a, b, c) in its own orientation: w_bc[e] =
    (b, c) and w_geo[e] its geometry in the two frames of the propagation (columns ``G_*`` of
    :mod:`._dgpc_kernels`), so that a pop reads contiguous memory and recomputes nothing. A
    face with a repeated vertex is listed once per occurrence; the kernel copes.
    """
    flat = faces.ravel()
    order = np.argsort(flat, kind="stable")
    w_bc = np.empty((len(order), 2), dtype=np.int32)
    geo = np.empty((len(order), 8), dtype=np.float64)
    _fill_wedges(faces, face_len, face_2a, order, w_bc, geo)
    w_ptr = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=nv), out=w_ptr[1:])
    return w_ptr, w_bc, geo, order


def _corners(faces: np.ndarray, face_len: np.ndarray, nv: int) -> np.ndarray:
    """(V,) bool: reflex boundary vertices (angle sum > pi), the pseudo-source candidates.

    Shortest paths bend through these vertices and through saddles (interior angle sum > 2 pi).
    Saddles are left out on purpose: on the steep graph surface of the benchmark, half of the
    vertices are saddles and treating them as pseudo-sources made the distances up to 1.3 h too
    short (against 0.11 h without, when the sources were 3-D chords); with the carried
    fan-angle sources they change nothing measurable (30 rows, same figures).
    """
    if len(faces) == 0:
        return np.zeros(nv, dtype=np.bool_)
    a = face_len  # a[:, c] is the length opposite corner c
    b, c = np.roll(a, -1, axis=1), np.roll(a, -2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.clip((b * b + c * c - a * a) / (2 * b * c), -1.0, 1.0)
    ang = np.nan_to_num(np.arccos(cos))
    total = np.bincount(faces.ravel(), weights=ang.ravel(), minlength=nv)
    e = np.sort(np.stack([faces[:, [1, 2]], faces[:, [2, 0]], faces[:, [0, 1]]], axis=1).reshape(-1, 2), axis=1)
    # edges as int64 keys: np.unique(axis=0) took 0.23 s on 82k faces, this 0.02 s
    keys, count = np.unique(e[:, 0] * np.int64(nv) + e[:, 1], return_counts=True)
    once = keys[count == 1]
    boundary = np.zeros(nv, dtype=np.bool_)
    boundary[once // nv] = True
    boundary[once % nv] = True
    return boundary & (total > np.pi * (1 + 1e-9) + 1e-9)


def _locality_order(vertices: np.ndarray) -> np.ndarray:
    """(V,) int32 permutation (kernel order -> caller's vertex): along a Morton (Z-order) curve.

    The kernel's data of nearby vertices then lie nearby in memory: on the random-point sphere
    (whose hull numbers its vertices in random order) rows ran 1.4x slower than on the
    icosphere for fewer heap pops before this (cache misses on the wedge arrays).
    """
    nv = len(vertices)
    if nv == 0:
        return np.zeros(0, dtype=np.int32)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    q = ((vertices - lo) / np.maximum(hi - lo, 1e-300) * 1023.0).astype(np.int64)
    code = np.zeros(nv, dtype=np.int64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
    return np.argsort(code, kind="stable").astype(np.int32)


def truncated_balls(vertices, faces, sources, radii, *, threads=None, fork_safe=False, exact_saddle_rows=True):
    """Truncated geodesic balls {p : d(p, x) <= r_x} of every source x, as CSR.

    Parameters
    ----------
    vertices : (V, 3) float64 array_like
        Vertex positions (any real dtype, converted to float64).
    faces : (F, 3) integer array_like
        Triangles, indices into ``vertices``. Boundaries, several connected components and
        non-manifold edges are allowed (see the module docstring).
    sources : (S,) integer array_like
        Source vertex of each row (repeats allowed).
    radii : float or (S,) float64 array_like
        Truncation radius r_x of each row (>= 0, finite), in the units of ``vertices``.
    threads : int, optional
        Number of Numba threads for this call (default: ``numba.get_num_threads()``); the
        result is bitwise identical for every value.
    fork_safe : bool
        Run one thread with a copy of the kernel compiled without ``parallel=True``, which never
        touches Numba's threading layer: for processes forked from one that used it (the OpenMP
        layer aborts them). Same results bit for bit, at the speed of one thread.
    exact_saddle_rows : bool
        Recompute exactly (:mod:`torch_lbo.geodesics.windows`) every row whose saddles may put
        DGPC off by more than :data:`~torch_lbo.geodesics.windows.SADDLE_BOUND` (0.002) mean edge
        lengths (r times the sum of the angle excesses in its ball), where DGPC runs long (up to
        0.033 h measured on the steep graph); default True. Smooth convex meshes have no saddle
        and run DGPC alone; meshes full of saddles (scans, steep graphs) cost ~10x more per row
        (docs/geodesics-dgpc.md). False: DGPC alone.

    Returns
    -------
    indptr : (S+1,) int64
        Row ``i`` owns entries ``indptr[i]:indptr[i+1]``.
    indices : (nnz,) int32
        Vertices of each ball, sorted increasingly within each row; the source is included.
    distances : (nnz,) float64
        Approximate geodesic distance of each entry to its row's source, <= ``radii[i]``;
        exactly 0.0 for the source itself.

    Raises
    ------
    ValueError
        On arrays of the wrong shape, dtype or range (the message names the argument).
    """
    vertices, faces, sources, radii = _check_inputs(vertices, faces, sources, radii)
    caller = (vertices, faces, sources)
    nv, ns = vertices.shape[0], sources.shape[0]
    workers = worker_count(threads, fork_safe)
    if ns == 0:
        return np.zeros(1, dtype=np.int64), np.zeros(0, np.int32), np.zeros(0, np.float64)

    # the kernel works in its own vertex order (nearby vertices nearby in memory)
    label = _locality_order(vertices)
    internal = np.empty(nv, dtype=np.int32)
    internal[label] = np.arange(nv, dtype=np.int32)
    vertices, faces = np.ascontiguousarray(vertices[label]), internal[faces].astype(np.int64)
    sources = internal[sources].astype(np.int64)
    face_len, face_2a = _face_geometry(vertices, faces)
    w_ptr, w_bc, w_geo, order = _wedges(faces, face_len, face_2a, nv)
    w_fan, vfan = fan_columns(faces, face_len, order, nv)
    mesh = (w_ptr, w_bc, w_geo, _corners(faces, face_len, nv), label, internal, w_fan, vfan)
    margin = _MARGIN_EDGES * float(face_len.mean()) if len(faces) else 0.0
    cap = max(1, _capacity_guess(vertices, face_2a, float(radii.max())))
    # the rows that saddles may put off go to the exact windows, the others to DGPC
    exact_rows = np.zeros(0, dtype=np.int64)
    if exact_saddle_rows and len(faces):
        excess = np.where(vfan[:, 0] > 0.0, vfan[:, 0] - 2.0 * np.pi, 0.0)[internal]
        exact_rows = saddle_rows(caller[0], caller[2], radii, excess, float(face_len.mean()))
    dgpc_rows = np.setdiff1d(np.arange(ns), exact_rows)
    all_radii, sources, radii, ns = radii, sources[dgpc_rows], radii[dgpc_rows], len(dgpc_rows)
    # per-worker scratch, clean between rows: distance, state, heap position, heap keys, heap
    # vertices, touched list, pseudo-source, its offset, and per vertex
    # (fan angle, cos, sin) towards its source, then what sets them at the pop (see _one_ball)
    scratch = (
        None
        if not ns
        else (
            np.full((workers, nv), np.inf),
            np.zeros((workers, nv), dtype=np.int8),
            np.zeros((workers, nv), dtype=np.int32),
            np.zeros((workers, nv), dtype=np.float64),
            np.zeros((workers, nv), dtype=np.int32),
            np.zeros((workers, nv), dtype=np.int32),
            np.zeros((workers, nv), dtype=np.int32),
            np.zeros((workers, nv), dtype=np.float64),
            np.zeros((workers, nv, 8), dtype=np.float64),
        )
    )

    block = _balls_block_serial if fork_safe else _balls_block
    sizes_all = np.zeros(ns, dtype=np.int64)
    parts_idx, parts_d = [], []
    start = 0
    # (Numba's thread count for this call; its warning about _one_ball's parallel=True silenced)
    with ThreadCount(threads, fork_safe):
        while start < ns:
            stop = min(ns, start + max(4 * workers, _SLAB_ENTRIES // cap))
            nb = stop - start
            out_idx = np.empty(nb * cap, dtype=np.int32)
            out_d = np.empty(nb * cap, dtype=np.float64)
            sizes = np.zeros(nb, dtype=np.int64)
            block(mesh, sources[start:stop], radii[start:stop], margin, cap, scratch, out_idx, out_d, sizes)
            # balls that did not fit: rerun them alone at their now known size
            over = np.flatnonzero(sizes > cap)
            big = int(sizes[over].max()) if len(over) else 0
            o_idx = np.empty(len(over) * big, dtype=np.int32)
            o_d = np.empty(len(over) * big, dtype=np.float64)
            if len(over):
                o_sizes = np.zeros(len(over), dtype=np.int64)
                block(
                    mesh,
                    sources[start:stop][over],
                    radii[start:stop][over],
                    margin,
                    big,
                    scratch,
                    o_idx,
                    o_d,
                    o_sizes,
                )
                cap = max(cap, big)  # later blocks: room for balls this large
            idx_blk = np.empty(int(sizes.sum()), dtype=np.int32)
            d_blk = np.empty(len(idx_blk), dtype=np.float64)
            _compact(sizes, out_idx.shape[0] // nb, out_idx, out_d, over, big, o_idx, o_d, idx_blk, d_blk)
            del out_idx, out_d, o_idx, o_d
            sizes_all[start:stop] = sizes
            parts_idx.append(idx_blk)
            parts_d.append(d_blk)
            start = stop
        idx, dist = [], []
        if len(exact_rows):
            w_mesh = window_mesh(caller[0], caller[1])
            cap = max(1, _capacity_guess(vertices, face_2a, float(all_radii[exact_rows].max())))
            idx, dist = balls_for_rows(
                w_mesh, nv, caller[2], all_radii, exact_rows, cap, workers=workers, fork_safe=fork_safe
            )
    indptr = np.zeros(ns + 1, dtype=np.int64)
    np.cumsum(sizes_all, out=indptr[1:])
    indices = np.concatenate(parts_idx) if parts_idx else np.zeros(0, np.int32)
    distances = np.concatenate(parts_d) if parts_d else np.zeros(0)
    if not len(exact_rows):
        return indptr, indices, distances
    return merge_rows(len(all_radii), dgpc_rows, (indptr, indices, distances), exact_rows, idx, dist)


def geodesic_distance_matrix(vertices, faces, radius, *, sources=None, threads=None):
    """Truncated geodesic distances as a sparse (S, V) matrix.

    Parameters
    ----------
    vertices : (V, 3) float64 array_like
    faces : (F, 3) integer array_like
    radius : float or (S,) float64 array_like
        Truncation radius of every row (or of each row).
    sources : (S,) integer array_like, optional
        Row sources; default every vertex, in order (S = V).
    threads : int, optional
        As in :func:`truncated_balls`.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (S, V), float64
        Entry (i, p) is d(p, sources[i]) for every p with d <= radius, with sorted column
        indices (int32). Vertices beyond the radius (or in another connected component) are
        absent, i.e. implicit zeros. **The diagonal entries (i, sources[i]) are stored as
        explicit zeros** (as is any vertex at distance 0, e.g. a duplicate of the source): use
        the sparsity pattern, not the values, to test membership, and do not call
        ``eliminate_zeros`` if the pattern matters.
    """
    vertices = np.asarray(vertices)
    if sources is None:
        sources = np.arange(vertices.shape[0] if vertices.ndim == 2 else 0, dtype=np.int64)
    indptr, indices, distances = truncated_balls(vertices, faces, sources, radius, threads=threads)
    return sp.csr_matrix((distances, indices, indptr), shape=(len(indptr) - 1, vertices.shape[0]))
