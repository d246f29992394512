"""Compiled kernels of :mod:`torch_lbo.geodesics.dgpc` (the propagation of one ball, the blocks).

See the docstring of :mod:`torch_lbo.geodesics.dgpc` for the algorithm.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# Vertex states in the per-thread scratch.
_UNSEEN = 0  # distance inf, not in the heap
_OPEN = 1  # tentative distance, in the heap
_FROZEN = 2  # one ring of the source: exact edge length, in the heap, never updated
_FINAL = 3  # popped

# A finalised vertex is reopened when its distance drops below this fraction of its value.
_REOPEN = 1.0 - 1e-6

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
            sizes[i] = _one_ball(
                mesh,
                sources[i],
                radii[i],
                radii[i] + margin,
                dist[w],
                state[w],
                pos[w],
                heap[w],
                touched[w],
                psrc[w],
                poff[w],
                spos[w],
                out_idx[lo : lo + cap],
                out_d[lo : lo + cap],
            )


@njit(cache=True)
def _balls_block_serial(mesh, sources, radii, margin, cap, scratch, out_idx, out_d, sizes):
    """:func:`_balls_block` without the threading layer (threads == 1, forked workers).

    Numba's OpenMP layer aborts a forked child that touches it once the parent has started its
    threads; this version never does. Same row code, so bitwise the same results.

    Worker w takes rows w, w + workers, ...: each row is computed by one thread from clean
    scratch, so the result does not depend on the number of workers.
    """
    dist, state, pos, heap, touched, psrc, poff, spos = scratch
    nw = dist.shape[0]
    nr = sources.shape[0]
    for w in range(nw):
        for i in range(w, nr, nw):
            lo = i * cap
            sizes[i] = _one_ball(
                mesh,
                sources[i],
                radii[i],
                radii[i] + margin,
                dist[w],
                state[w],
                pos[w],
                heap[w],
                touched[w],
                psrc[w],
                poff[w],
                spos[w],
                out_idx[lo : lo + cap],
                out_d[lo : lo + cap],
            )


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
