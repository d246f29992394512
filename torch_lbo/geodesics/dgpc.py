"""Truncated geodesic balls by DGPC-style propagation, compiled with Numba.

For every source vertex x and radius r_x this computes the ball {p : d(p, x) <= r_x} with the
distances, in the spirit of the discrete geodesic polar coordinates of Melvær & Reimers
("Geodesic polar coordinates on polygonal meshes", CGF 31(8), 2012):

* a priority queue of vertices keyed by their tentative distance (an array-based, indexed
  binary heap with decrease-key);
* the source is at distance exactly 0 and its one ring at the exact edge lengths (an edge is a
  shortest path between its end points on any triangle mesh), which no later update changes;
* each popped (finalised) vertex i updates the far corner k of each of its incident triangles
  (i, j, k): when j is already finalised, the triangle is unfolded into its plane and the
  virtual source is placed by trilateration (the 2-D point at distance U_i from i and U_j from
  j, on the other side of the line ij from k); its distance to k is a candidate when the ray
  from the virtual source to k crosses the edge ij inside. A Dijkstra update U_i + |ik| is
  always a candidate too (it is the update used when trilateration fails, i.e.
  |U_i - U_j| > |ij|, or when the ray misses the edge: then the geodesic goes through a
  vertex). The minimum is kept;
* label correcting: a vertex already popped whose distance later drops by more than a relative
  1e-6 (through a triangle whose third corner was popped after it, as happens all the time
  around obtuse triangles) is put back in the queue. Without this the thin, obtuse triangles
  of an ellipsoid's rim only ever get Dijkstra updates (measured 1.4 h too long instead of
  0.01 h);
* the propagation goes on to r_x + (longest edge of the mesh) and keeps the vertices with
  d <= r_x: a vertex just inside r_x gets its trilateration from a triangle whose third corner
  may lie just beyond r_x (without the margin the rim of every ball is Dijkstra-like).

Known weakness: behind a reflex boundary corner (the geodesic bends around a boundary vertex)
and across saddles, triangles mixing corner-routed and direct distances fall back to Dijkstra
updates, and the distances there run too long (measured 0.4 h at 25 h behind the corner of a
flat L-shape, where they are never shorter than exact; up to 0.09 h on a steep graph surface).

The propagation runs on the whole mesh (no patch extraction) and only moves across faces, so
it never leaves the source's connected component, even when another component touches it in
space. Boundary edges simply have one triangle. Non-manifold edges (used by more than two
faces) need no special case: every face of the popped vertex is visited from the vertex ->
faces table, so the wavefront goes into every sheet that meets at the edge; the distances on
each sheet are those of that sheet glued along the edge. Degenerate faces (a repeated vertex,
zero area) only give Dijkstra updates.

Rows are independent and each row is computed sequentially by one thread, so the result is
bitwise identical whatever the number of threads.

Accuracy: the distances are approximations of the exact polyhedral distances (MMP); see
docs/geodesics-dgpc.md for the measured errors (a small fraction of the mean edge length h,
not growing under refinement). Cost: the functions are compiled on first use and cached on
disk (``cache=True``); the first call in a fresh process with an empty cache compiles for a
few seconds, later processes load the cache (see docs/geodesics-dgpc.md for the figures).
"""

from __future__ import annotations

import math
import numbers

import numba
import numpy as np
import scipy.sparse as sp
from numba import njit, prange

from ..geometry import face_areas

__all__ = ["geodesic_distance_matrix", "truncated_balls"]

# Vertex states in the per-thread scratch.
_UNSEEN = 0  # distance inf, not in the heap
_OPEN = 1  # tentative distance, in the heap
_FROZEN = 2  # one ring of the source: exact edge length, in the heap, never updated
_FINAL = 3  # popped

# A finalised vertex is reopened when its distance drops below this fraction of its value.
_REOPEN = 1.0 - 1e-6

# The propagation goes on to r + _MARGIN_EDGES * (longest edge): a vertex k just inside r gets
# its trilateration update from a triangle (i, j, k) whose corner j may lie beyond r; without
# the margin, the vertices near the rim of the ball fall back to Dijkstra updates.
_MARGIN_EDGES = 1.0

# Entries of the per-block output slab (rows x capacity); 12 bytes each.
_SLAB_ENTRIES = 1 << 21


# --------------------------------------------------------------------------------------------
# compiled kernels
# --------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _sift_up(heap, pos, key, p):
    v = heap[p]
    kv = key[v]
    while p > 0:
        parent = (p - 1) >> 1
        u = heap[parent]
        if key[u] <= kv:
            break
        heap[p] = u
        pos[u] = p
        p = parent
    heap[p] = v
    pos[v] = p


@njit(cache=True, inline="always")
def _sift_down(heap, pos, key, p, n):
    v = heap[p]
    kv = key[v]
    while True:
        c = 2 * p + 1
        if c >= n:
            break
        if c + 1 < n and key[heap[c + 1]] < key[heap[c]]:
            c += 1
        u = heap[c]
        if key[u] >= kv:
            break
        heap[p] = u
        pos[u] = p
        p = c
    heap[p] = v
    pos[v] = p


@njit(cache=True, inline="always")
def _edge_length(vert, a, b):
    dx = vert[b, 0] - vert[a, 0]
    dy = vert[b, 1] - vert[a, 1]
    dz = vert[b, 2] - vert[a, 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, inline="always")
def _trilaterate(ln, lik, ljk, twice_area, ui, uj):
    """Distance at k from the virtual source of edge (i, j), in the plane of triangle (i, j, k).

    The triangle is given by its edge lengths |ij| = ln, |ik|, |jk| and twice its area.
    Returns inf when the triangle is degenerate, when no point is at distance ui from i and uj
    from j, or when the segment from the virtual source to k does not cross the edge ij.
    """
    if not (ln > 0.0 and twice_area > 0.0):
        return np.inf
    # k unfolded: i at (0, 0), j at (ln, 0), k at (kx, ky) with ky > 0
    kx = (lik * lik + ln * ln - ljk * ljk) / (2.0 * ln)
    ky = twice_area / ln
    sx = (ui * ui - uj * uj + ln * ln) / (2.0 * ln)
    sy2 = ui * ui - sx * sx
    if sy2 < 0.0:
        return np.inf
    sy = -math.sqrt(sy2)
    # the segment from s to k meets the line y = 0 at s + t (k - s)
    t = -sy / (ky - sy)
    x = sx + t * (kx - sx)
    if x < 0.0 or x > ln:
        return np.inf
    dx = kx - sx
    dy = ky - sy
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True, inline="always")
def _trilaterate_at(ln, lik, ljk, twice_area, ui, uj):
    """As :func:`_trilaterate`, also returning the virtual source (qx, qy) and k (kx, ky) in the
    triangle's frame (i at the origin, j at (ln, 0), k above)."""
    if not (ln > 0.0 and twice_area > 0.0):
        return np.inf, 0.0, 0.0, 0.0, 1.0
    kx = (lik * lik + ln * ln - ljk * ljk) / (2.0 * ln)
    ky = twice_area / ln
    sx = (ui * ui - uj * uj + ln * ln) / (2.0 * ln)
    sy2 = ui * ui - sx * sx
    if sy2 < 0.0:
        return np.inf, 0.0, 0.0, kx, ky
    sy = -math.sqrt(sy2)
    t = -sy / (ky - sy)
    x = sx + t * (kx - sx)
    if x < 0.0 or x > ln:
        return np.inf, 0.0, 0.0, kx, ky
    dx = kx - sx
    dy = ky - sy
    return math.sqrt(dx * dx + dy * dy), sx, sy, kx, ky


@njit(cache=True, inline="always")
def _normal(vert, a, b, c, twice_area):
    """Unit normal of the triangle (a, b, c) of this doubled area (> 0)."""
    ux, uy, uz = vert[b, 0] - vert[a, 0], vert[b, 1] - vert[a, 1], vert[b, 2] - vert[a, 2]
    vx, vy, vz = vert[c, 0] - vert[a, 0], vert[c, 1] - vert[a, 1], vert[c, 2] - vert[a, 2]
    return (uy * vz - uz * vy) / twice_area, (uz * vx - ux * vz) / twice_area, (ux * vy - uy * vx) / twice_area


@njit(cache=True)
def _relax(k, cand, cs, co, sx, sy, sz, dist, state, pos, heap, touched, psrc, poff, spos, nt, n):
    """Lower k's tentative distance to ``cand`` (via pseudo-source ``cs`` at offset ``co``).

    Returns the new (touched count, heap size).
    """
    s = state[k]
    if s == _FROZEN:
        return nt, n
    if s == _FINAL:
        # label correcting: a finalised vertex that gets a clearly shorter distance (through a
        # triangle whose other corner was finalised after it) is reopened
        if cand < dist[k] * _REOPEN:
            dist[k] = cand
            psrc[k] = cs
            poff[k] = co
            spos[k, 0], spos[k, 1], spos[k, 2] = sx, sy, sz
            state[k] = _OPEN
            heap[n] = k
            n += 1
            _sift_up(heap, pos, dist, n - 1)
        return nt, n
    if cand < dist[k]:
        dist[k] = cand
        psrc[k] = cs
        poff[k] = co
        spos[k, 0], spos[k, 1], spos[k, 2] = sx, sy, sz
        if s == _UNSEEN:
            state[k] = _OPEN
            touched[nt] = k
            nt += 1
            heap[n] = k
            n += 1
            _sift_up(heap, pos, dist, n - 1)
        else:
            _sift_up(heap, pos, dist, pos[k])
    return nt, n


@njit(cache=True)
def _one_ball(mesh, src, radius, reach, dist, state, pos, heap, touched, psrc, poff, spos, out_idx, out_d):
    """Propagate from ``src`` up to ``radius``; write the sorted ball when it fits.

    The scratch arrays (V,) come in clean (dist inf, state _UNSEEN) and are left clean.
    Returns the ball's size (written into ``out_idx``/``out_d`` only if <= their length).
    """
    faces, face_len, face_2a, vf_ptr, vf_face, vert, corner = mesh
    nt = 0
    n = 0
    dist[src] = 0.0
    psrc[src] = src
    poff[src] = 0.0
    state[src] = _FINAL
    touched[nt] = src
    nt += 1
    for e in range(vf_ptr[src], vf_ptr[src + 1]):
        f = vf_face[e]
        ca = 0 if faces[f, 0] == src else (1 if faces[f, 1] == src else 2)
        for side in range(2):
            c = (ca + 1 + side) % 3
            v = faces[f, c]
            if state[v] != _UNSEEN:
                continue
            # |src v| is the length of the edge opposite the third corner
            dist[v] = face_len[f, (ca + 2 - side) % 3]
            psrc[v] = src
            poff[v] = 0.0
            state[v] = _FROZEN
            touched[nt] = v
            nt += 1
            heap[n] = v
            n += 1
            _sift_up(heap, pos, dist, n - 1)
    while n > 0:
        a = heap[0]
        ua = dist[a]
        if ua > reach:
            break
        n -= 1
        if n > 0:
            heap[0] = heap[n]
            pos[heap[0]] = 0
            _sift_down(heap, pos, dist, 0, n)
        state[a] = _FINAL
        psa = psrc[a]
        poa = poff[a]
        for e in range(vf_ptr[a], vf_ptr[a + 1]):
            f = vf_face[e]
            # the triangle as (a, b, c) in its own orientation, a at corner ca
            ca = 0 if faces[f, 0] == a else (1 if faces[f, 1] == a else 2)
            cb = (ca + 1) % 3
            cc = (ca + 2) % 3
            b, c = faces[f, cb], faces[f, cc]
            l_bc, l_ca, l_ab = face_len[f, ca], face_len[f, cb], face_len[f, cc]
            for side in range(2):
                if side == 0:
                    k, j, l_ak, l_aj = b, c, l_ab, l_ca
                else:
                    k, j, l_ak, l_aj = c, b, l_ca, l_ab
                if k == a or state[k] == _FROZEN:
                    continue
                cand = ua + l_ak
                if corner[a]:
                    # Dijkstra through a saddle or reflex boundary corner: a becomes the
                    # pseudo-source of k (its own family of distances U_a + |a x|)
                    cs, co, sx, sy, sz = a, ua, vert[a, 0], vert[a, 1], vert[a, 2]
                else:
                    cs, co, sx, sy, sz = src, 0.0, 0.0, 0.0, 0.0
                if psa != src:
                    # the virtual source of a's family, in space (exact on flat pieces)
                    dx = spos[a, 0] - vert[k, 0]
                    dy = spos[a, 1] - vert[k, 1]
                    dz = spos[a, 2] - vert[k, 2]
                    t = poa + math.sqrt(dx * dx + dy * dy + dz * dz)
                    # (only outwards, t > U_a: no update cycles between a and k)
                    if ua < t < cand and face_2a[f] > 0.0:
                        # k's virtual source: in the triangle's plane, at distance t - poa from
                        # k towards a's (so that the chord never spans more than one triangle)
                        nx, ny, nz = _normal(vert, a, b, c, face_2a[f])
                        w = dx * nx + dy * ny + dz * nz
                        dx -= w * nx
                        dy -= w * ny
                        dz -= w * nz
                        ln = math.sqrt(dx * dx + dy * dy + dz * dz)
                        if ln > 0.0:
                            g = (t - poa) / ln
                            cand, cs, co = t, psa, poa
                            sx, sy, sz = vert[k, 0] + g * dx, vert[k, 1] + g * dy, vert[k, 2] + g * dz
                if j != a and j != k and state[j] == _FINAL:
                    if psa != src and psrc[j] == psa and poff[j] == poa:
                        # a and j in one pseudo-source's family: trilaterate its virtual
                        # source from the distances to it, in the triangle's plane
                        d, qx, qy, kx, ky = _trilaterate_at(l_aj, l_ak, l_bc, face_2a[f], ua - poa, dist[j] - poa)
                        if poa + d < cand:
                            cand, cs, co = poa + d, psa, poa
                            # back to space: a + qx e1 + qy e2 (e1 along aj, e2 towards k)
                            e1x = (vert[j, 0] - vert[a, 0]) / l_aj
                            e1y = (vert[j, 1] - vert[a, 1]) / l_aj
                            e1z = (vert[j, 2] - vert[a, 2]) / l_aj
                            e2x = (vert[k, 0] - vert[a, 0] - kx * e1x) / ky
                            e2y = (vert[k, 1] - vert[a, 1] - kx * e1y) / ky
                            e2z = (vert[k, 2] - vert[a, 2] - kx * e1z) / ky
                            sx = vert[a, 0] + qx * e1x + qy * e2x
                            sy = vert[a, 1] + qx * e1y + qy * e2y
                            sz = vert[a, 2] + qx * e1z + qy * e2z
                    else:
                        # the root's family (or mixed): trilaterate from the plain distances
                        t = _trilaterate(l_aj, l_ak, l_bc, face_2a[f], ua, dist[j])
                        if t < cand:
                            cand, cs, co, sx, sy, sz = t, src, 0.0, 0.0, 0.0, 0.0
                nt, n = _relax(k, cand, cs, co, sx, sy, sz, dist, state, pos, heap, touched, psrc, poff, spos, nt, n)
    # the ball: every finalised vertex (all at distance <= radius)
    m = 0
    cap = out_idx.shape[0]
    for t in range(nt):
        v = touched[t]
        if state[v] == _FINAL and dist[v] <= radius:
            if m < cap:
                out_idx[m] = v
            m += 1
    if m <= cap:
        out_idx[:m].sort()
        for q in range(m):
            out_d[q] = dist[out_idx[q]]
    for t in range(nt):
        v = touched[t]
        dist[v] = np.inf
        state[v] = _UNSEEN
    return m


@njit(cache=True, parallel=True)
def _balls_block(mesh, sources, radii, margin, cap, scratch, out_idx, out_d, sizes):
    """Balls of ``sources`` into a (rows x cap) slab; ``scratch`` holds (workers, V) arrays.

    Worker w takes rows w, w + workers, ...: each row is computed by one thread from clean
    scratch, so the result does not depend on the number of workers.
    """
    dist, state, pos, heap, touched, psrc, poff, spos = scratch
    nw = dist.shape[0]
    nr = sources.shape[0]
    for w in prange(nw):
        for i in range(w, nr, nw):
            lo = i * cap
            sizes[i] = _one_ball(mesh, sources[i], radii[i], radii[i] + margin, dist[w], state[w], pos[w], heap[w],
                                 touched[w], psrc[w], poff[w], spos[w], out_idx[lo:lo + cap],
                                 out_d[lo:lo + cap])


@njit(cache=True)
def _compact(sizes, cap, out_idx, out_d, over, big, o_idx, o_d, idx, dst):
    """Rows of the slab (and, for the rows ``over`` that did not fit, of the rerun slab) end to end."""
    q = 0
    r = 0
    for i in range(sizes.shape[0]):
        m = sizes[i]
        if m <= cap:
            src_i, src_d, lo = out_idx, out_d, i * cap
        else:
            while over[r] != i:
                r += 1
            src_i, src_d, lo = o_idx, o_d, r * big
        for t in range(m):
            idx[q + t] = src_i[lo + t]
            dst[q + t] = src_d[lo + t]
        q += m


# --------------------------------------------------------------------------------------------
# Python API
# --------------------------------------------------------------------------------------------


def _check_inputs(vertices, faces, sources, radii):
    vertices = np.asarray(vertices)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.issubdtype(vertices.dtype, np.number):
        raise ValueError(f"vertices must be a (V, 3) real array, got shape {vertices.shape} and dtype {vertices.dtype}")
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if not np.isfinite(vertices).all():
        raise ValueError(f"vertices (shape {vertices.shape}) contain NaN or inf")
    nv = vertices.shape[0]
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not (np.issubdtype(faces.dtype, np.integer) or faces.size == 0):
        raise ValueError(f"faces must be a (F, 3) integer array, got shape {faces.shape} and dtype {faces.dtype}")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= nv):
        raise ValueError(f"faces (shape {faces.shape}) index vertices outside 0..{nv - 1} "
                         f"(min {faces.min()}, max {faces.max()})")
    if sources is None:
        sources = np.arange(nv, dtype=np.int64)
    sources = np.asarray(sources)
    if sources.ndim != 1 or not (np.issubdtype(sources.dtype, np.integer) or sources.size == 0):
        raise ValueError(f"sources must be a (S,) integer array, got shape {sources.shape} and dtype {sources.dtype}")
    sources = np.ascontiguousarray(sources, dtype=np.int64)
    if sources.size and (sources.min() < 0 or sources.max() >= nv):
        raise ValueError(f"sources (shape {sources.shape}) must index vertices 0..{nv - 1} "
                         f"(min {sources.min()}, max {sources.max()})")
    radii = np.asarray(radii)
    if not np.issubdtype(radii.dtype, np.number) or np.iscomplexobj(radii):
        raise ValueError(f"radii must be real, got dtype {radii.dtype}")
    if radii.ndim == 0:
        radii = np.full(sources.shape[0], float(radii))
    elif radii.shape != sources.shape:
        raise ValueError(f"radii must be a scalar or have the shape of sources {sources.shape}, got {radii.shape}")
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    if not (np.isfinite(radii).all() and (radii >= 0).all()):
        raise ValueError(f"radii (shape {radii.shape}) must be finite and >= 0")
    return vertices, faces, sources, radii


def _vertex_faces(faces: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """vertex -> incident faces as CSR: (vf_ptr (V+1,) int64, vf_face (3F,) int64).

    A face with a repeated vertex is listed once per occurrence; the kernel copes.
    """
    flat = faces.ravel()
    vf_face = (np.argsort(flat, kind="stable") // 3).astype(np.int64)
    vf_ptr = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=nv), out=vf_ptr[1:])
    return vf_ptr, vf_face


def _face_geometry(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3) float64 length of the edge opposite each corner, (F,) float64 twice the area."""
    p = vertices[faces]
    face_len = np.stack([np.linalg.norm(p[:, (c + 2) % 3] - p[:, (c + 1) % 3], axis=1) for c in range(3)], axis=1)
    face_2a = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return np.ascontiguousarray(face_len), face_2a


def _corners(faces: np.ndarray, face_len: np.ndarray, nv: int) -> np.ndarray:
    """(V,) bool: reflex boundary vertices (angle sum > pi), the pseudo-source candidates.

    Shortest paths bend through these vertices and through saddles (interior angle sum > 2 pi).
    Saddles are left out on purpose: on the steep graph surface of the benchmark, half of the
    vertices are saddles and treating them as pseudo-sources made the distances up to 1.3 h too
    short (against 0.11 h without); the virtual-source chords cut across the curved surface.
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
    edges, count = np.unique(e, axis=0, return_counts=True)
    boundary = np.zeros(nv, dtype=np.bool_)
    boundary[edges[count == 1].ravel()] = True
    return boundary & (total > np.pi * (1 + 1e-9) + 1e-9)


def _capacity_guess(vertices, faces, radius: float) -> int:
    """Expected vertices in a ball of this radius (flat-disc estimate), with margin."""
    area = float(face_areas(vertices, faces).sum()) if len(faces) else 0.0
    per_vertex = area / max(len(vertices), 1)
    est = np.pi * radius**2 / per_vertex if per_vertex > 0 else len(vertices)
    return int(min(len(vertices), 1.5 * est + 32))


def truncated_balls(vertices, faces, sources, radii, *, threads=None):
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
    nv, ns = vertices.shape[0], sources.shape[0]
    if threads is not None:
        if not isinstance(threads, numbers.Integral) or not 1 <= threads <= numba.config.NUMBA_NUM_THREADS:
            raise ValueError(f"threads must be an integer in 1..{numba.config.NUMBA_NUM_THREADS}, got {threads!r}")
        threads = int(threads)
    indptr = np.zeros(ns + 1, dtype=np.int64)
    if ns == 0:
        return indptr, np.zeros(0, np.int32), np.zeros(0, np.float64)

    previous = numba.get_num_threads()
    workers = previous if threads is None else threads
    vf_ptr, vf_face = _vertex_faces(faces, nv)
    face_len, face_2a = _face_geometry(vertices, faces)
    mesh = (faces, face_len, face_2a, vf_ptr, vf_face, vertices, _corners(faces, face_len, nv))
    margin = _MARGIN_EDGES * float(face_len.max()) if len(faces) else 0.0
    cap = max(1, _capacity_guess(vertices, faces, float(radii.max())))
    # per-worker scratch, clean between rows: distance, state, heap position, heap, touched list
    scratch = (np.full((workers, nv), np.inf), np.zeros((workers, nv), dtype=np.int8),
               np.zeros((workers, nv), dtype=np.int64), np.zeros((workers, nv), dtype=np.int64),
               np.zeros((workers, nv), dtype=np.int64), np.zeros((workers, nv), dtype=np.int64),
               np.zeros((workers, nv), dtype=np.float64), np.zeros((workers, nv, 3), dtype=np.float64))

    sizes_all = np.zeros(ns, dtype=np.int64)
    parts_idx, parts_d = [], []
    start = 0
    try:
        if threads is not None:
            numba.set_num_threads(threads)
        while start < ns:
            stop = min(ns, start + max(4 * workers, _SLAB_ENTRIES // cap))
            nb = stop - start
            out_idx = np.empty(nb * cap, dtype=np.int32)
            out_d = np.empty(nb * cap, dtype=np.float64)
            sizes = np.zeros(nb, dtype=np.int64)
            _balls_block(mesh, sources[start:stop], radii[start:stop], margin, cap, scratch, out_idx, out_d, sizes)
            # balls that did not fit: rerun them alone at their now known size
            over = np.flatnonzero(sizes > cap)
            big = int(sizes[over].max()) if len(over) else 0
            o_idx = np.empty(len(over) * big, dtype=np.int32)
            o_d = np.empty(len(over) * big, dtype=np.float64)
            if len(over):
                o_sizes = np.zeros(len(over), dtype=np.int64)
                _balls_block(mesh, sources[start:stop][over], radii[start:stop][over], margin, big, scratch, o_idx,
                             o_d, o_sizes)
                cap = max(cap, big)  # later blocks: room for balls this large
            idx_blk = np.empty(int(sizes.sum()), dtype=np.int32)
            d_blk = np.empty(len(idx_blk), dtype=np.float64)
            _compact(sizes, out_idx.shape[0] // nb, out_idx, out_d, over, big, o_idx, o_d, idx_blk, d_blk)
            del out_idx, out_d, o_idx, o_d
            sizes_all[start:stop] = sizes
            parts_idx.append(idx_blk)
            parts_d.append(d_blk)
            start = stop
    finally:
        if threads is not None:
            numba.set_num_threads(previous)
    np.cumsum(sizes_all, out=indptr[1:])
    indices = np.concatenate(parts_idx) if len(parts_idx) > 1 else parts_idx[0]
    distances = np.concatenate(parts_d) if len(parts_d) > 1 else parts_d[0]
    return indptr, indices, distances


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
