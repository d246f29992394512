"""Compiled kernels of :mod:`torch_lbo.geodesics.dgpc` (the propagation of one ball, the blocks).

See the docstring of :mod:`torch_lbo.geodesics.dgpc` for the algorithm. The mesh comes in as
per-vertex *wedges* (:func:`torch_lbo.geodesics.dgpc._wedges`): for each incident triangle
(a, b, c) of vertex a, in CSR order, the two other corners and the triangle already unfolded
in both frames the propagation needs, so that a pop streams through contiguous arrays.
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

# Columns of the wedge geometry (W, 8) float64: for the wedge of vertex a in triangle (a, b, c)
# |ab|, |ac|, then for side 0 (k = b, j = c; frame a = (0, 0), c = (|ac|, 0)) 1 / (2 |ac|),
# b = (kx, ky); for side 1 (k = c, j = b; frame a = (0, 0), b = (|ab|, 0)) 1 / (2 |ab|), c =
# (kx, ky). ky = 0 marks a degenerate triangle (no trilateration).
G_AB, G_AC, G_I0, G_KX0, G_KY0, G_I1, G_KX1, G_KY1 = range(8)


@njit(cache=True, inline="always")
def _sift_up(hk, hv, pos, p, key, v):
    """Put vertex v with this key at heap slot p or above."""
    while p > 0:
        parent = (p - 1) >> 1
        kp = hk[parent]
        if kp <= key:
            break
        u = hv[parent]
        hk[p] = kp
        hv[p] = u
        pos[u] = p
        p = parent
    hk[p] = key
    hv[p] = v
    pos[v] = p


@njit(cache=True, inline="always")
def _sift_down(hk, hv, pos, n, key, v):
    """Put vertex v with this key at the root slot or below (heap of n entries)."""
    p = 0
    while True:
        c = 2 * p + 1
        if c >= n:
            break
        kc = hk[c]
        if c + 1 < n and hk[c + 1] < kc:
            c += 1
            kc = hk[c]
        if kc >= key:
            break
        u = hv[c]
        hk[p] = kc
        hv[p] = u
        pos[u] = p
        p = c
    hk[p] = key
    hv[p] = v
    pos[v] = p


@njit(cache=True, inline="always")
def _trilaterate(ln, inv2ln, kx, ky, ui, uj):
    """Distance at k from the virtual source of edge (i, j), in the plane of triangle (i, j, k).

    Frame: i at (0, 0), j at (ln, 0), k at (kx, ky) with ky > 0 (ky = 0: degenerate, inf).
    Returns (distance, sx, sy): inf when no point is at distance ui from i and uj from j, or when
    the segment from that virtual source s = (sx, sy) (sy < 0) to k misses the edge ij.
    """
    if not ky > 0.0:
        return np.inf, 0.0, 0.0
    sx = (ui * ui - uj * uj) * inv2ln + 0.5 * ln
    sy2 = ui * ui - sx * sx
    if sy2 < 0.0:
        return np.inf, 0.0, 0.0
    sy = -math.sqrt(sy2)
    # the segment from s to k meets y = 0 at x, with x (ky - sy) = sx ky - sy kx
    cross = sx * ky - sy * kx
    if cross < 0.0 or cross > ln * (ky - sy):
        return np.inf, 0.0, 0.0
    dx = kx - sx
    dy = ky - sy
    return math.sqrt(dx * dx + dy * dy), sx, sy


@njit(cache=True, inline="always")
def _relax(k, cand, cs, co, sx, sy, sz, src, dist, state, pos, hk, hv, touched, psrc, poff, spos, nt, n):
    """Lower k's tentative distance to ``cand`` (via pseudo-source ``cs`` at offset ``co``).

    Returns the new (touched count, heap size).
    """
    s = state[k]
    if s == _FINAL:
        # label correcting: a finalised vertex that gets a clearly shorter distance (through a
        # triangle whose other corner was finalised after it) is reopened
        if not cand < dist[k] * _REOPEN:
            return nt, n
        state[k] = _OPEN
        n += 1
        _sift_up(hk, hv, pos, n - 1, cand, k)
    elif cand < dist[k]:
        if s == _UNSEEN:
            state[k] = _OPEN
            touched[nt] = k
            nt += 1
            n += 1
            _sift_up(hk, hv, pos, n - 1, cand, k)
        else:
            _sift_up(hk, hv, pos, pos[k], cand, k)
    else:
        return nt, n
    dist[k] = cand
    psrc[k] = cs
    if cs != src:  # (the root family never reads its offset or virtual source)
        poff[k] = co
        spos[k, 0], spos[k, 1], spos[k, 2] = sx, sy, sz
    return nt, n


@njit(cache=True, inline="always")
def _unit_normal(vert, a, b, c):
    """Unit normal of the triangle (a, b, c) (nonzero area)."""
    ux, uy, uz = vert[b, 0] - vert[a, 0], vert[b, 1] - vert[a, 1], vert[b, 2] - vert[a, 2]
    vx, vy, vz = vert[c, 0] - vert[a, 0], vert[c, 1] - vert[a, 1], vert[c, 2] - vert[a, 2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    s = math.sqrt(nx * nx + ny * ny + nz * nz)
    return nx / s, ny / s, nz / s


@njit(cache=True)
def _family_step(vert, spos, a, k, j_any, poa, ua, cand):
    """Candidate U_c + |S k| of a pseudo-source family member a for k (S moved into the plane
    of the triangle (a, k, j_any)), only outwards (> U_a). Returns (cand, taken, sx, sy, sz)."""
    dx = spos[a, 0] - vert[k, 0]
    dy = spos[a, 1] - vert[k, 1]
    dz = spos[a, 2] - vert[k, 2]
    t = poa + math.sqrt(dx * dx + dy * dy + dz * dz)
    if not (ua < t < cand):
        return cand, False, 0.0, 0.0, 0.0
    # k's virtual source: in the triangle's plane, at distance t - poa from k towards a's (so
    # that the chord never spans more than one triangle)
    nx, ny, nz = _unit_normal(vert, a, k, j_any)
    w = dx * nx + dy * ny + dz * nz
    dx -= w * nx
    dy -= w * ny
    dz -= w * nz
    ln = math.sqrt(dx * dx + dy * dy + dz * dz)
    if not ln > 0.0:
        return cand, False, 0.0, 0.0, 0.0
    g = (t - poa) / ln
    return t, True, vert[k, 0] + g * dx, vert[k, 1] + g * dy, vert[k, 2] + g * dz


# parallel=True although nothing in here runs in parallel (no prange, no array expressions: no
# threading-layer call, so the forked, serial path stays safe): Numba's parfor passes make this
# function 4-5x faster (measured 0.47 vs 1.8-2.0 ms per row on the ellipsoid, same run, called
# from a plain Python loop); _balls_block used to get that speed only by accident, and
# _balls_block_serial not at all.
@njit(cache=True, parallel=True)
def _one_ball(mesh, src, radius, reach, dist, state, pos, hk, hv, touched, psrc, poff, spos, out_idx, out_d):
    """Propagate from ``src`` up to ``reach``; write the sorted ball (d <= radius) when it fits.

    The mesh is in the kernel's own vertex order (``src`` too); the ball is written with the
    caller's numbers ``label[v]`` (``internal`` is the inverse map), sorted by them.

    The scratch arrays (V,) come in clean (dist inf, state _UNSEEN) and are left clean.
    Returns the ball's size (written into ``out_idx``/``out_d`` only if <= their length).
    """
    w_ptr, w_bc, w_geo, vert, corner, label, internal = mesh
    nt = 0
    n = 0
    dist[src] = 0.0
    psrc[src] = src
    state[src] = _FINAL
    touched[nt] = src
    nt += 1
    for e in range(w_ptr[src], w_ptr[src + 1]):
        for side in range(2):
            v = w_bc[e, side]
            if state[v] != _UNSEEN or v == src:
                continue
            # the exact edge length |src v|
            dist[v] = w_geo[e, G_AB if side == 0 else G_AC]
            psrc[v] = src
            state[v] = _FROZEN
            touched[nt] = v
            nt += 1
            n += 1
            _sift_up(hk, hv, pos, n - 1, dist[v], v)
    while n > 0:
        ua = hk[0]
        if ua > reach:
            break
        a = hv[0]
        n -= 1
        if n > 0:
            _sift_down(hk, hv, pos, n, hk[n], hv[n])
        state[a] = _FINAL
        psa = psrc[a]
        poa = poff[a] if psa != src else 0.0
        is_corner = corner[a]
        for e in range(w_ptr[a], w_ptr[a + 1]):
            b = w_bc[e, 0]
            c = w_bc[e, 1]
            for side in range(2):
                if side == 0:
                    k, j = b, c
                    l_ak = w_geo[e, G_AB]
                    l_aj = w_geo[e, G_AC]
                    inv2, kx, ky = w_geo[e, G_I0], w_geo[e, G_KX0], w_geo[e, G_KY0]
                else:
                    k, j = c, b
                    l_ak = w_geo[e, G_AC]
                    l_aj = w_geo[e, G_AB]
                    inv2, kx, ky = w_geo[e, G_I1], w_geo[e, G_KX1], w_geo[e, G_KY1]
                sk = state[k]
                if sk == _FROZEN or k == a:
                    continue
                cand = ua + l_ak
                if is_corner:
                    # Dijkstra through a reflex boundary corner: a becomes the pseudo-source
                    # of k (its own family of distances U_a + |a x|)
                    cs, co, sx, sy, sz = a, ua, vert[a, 0], vert[a, 1], vert[a, 2]
                else:
                    cs, co, sx, sy, sz = src, 0.0, 0.0, 0.0, 0.0
                if psa != src and ky > 0.0:
                    cand, taken, qx, qy, qz = _family_step(vert, spos, a, k, j, poa, ua, cand)
                    if taken:
                        cs, co, sx, sy, sz = psa, poa, qx, qy, qz
                if j != a and j != k and state[j] == _FINAL:
                    if psa != src and psrc[j] == psa and poff[j] == poa:
                        # a and j in one pseudo-source's family: trilaterate its virtual
                        # source from the distances to it, in the triangle's plane
                        d, qx, qy = _trilaterate(l_aj, inv2, kx, ky, ua - poa, dist[j] - poa)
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
                        d, qx, qy = _trilaterate(l_aj, inv2, kx, ky, ua, dist[j])
                        if d < cand:
                            cand, cs, co, sx, sy, sz = d, src, 0.0, 0.0, 0.0, 0.0
                nt, n = _relax(
                    k, cand, cs, co, sx, sy, sz, src, dist, state, pos, hk, hv, touched, psrc, poff, spos, nt, n
                )
    # the ball: every finalised vertex (all at distance <= radius)
    m = 0
    cap = out_idx.shape[0]
    for t in range(nt):
        v = touched[t]
        if state[v] == _FINAL and dist[v] <= radius:
            if m < cap:
                out_idx[m] = label[v]
            m += 1
    if m <= cap:
        # sorted by the caller's vertex numbers
        out_idx[:m].sort()
        for q in range(m):
            out_d[q] = dist[internal[out_idx[q]]]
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
    dist, state, pos, hk, hv, touched, psrc, poff, spos = scratch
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
                hk[w],
                hv[w],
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
    """
    dist, state, pos, hk, hv, touched, psrc, poff, spos = scratch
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
                hk[w],
                hv[w],
                touched[w],
                psrc[w],
                poff[w],
                spos[w],
                out_idx[lo : lo + cap],
                out_d[lo : lo + cap],
            )


@njit(cache=True)
def _fill_wedges(faces, face_len, face_2a, order, w_bc, geo):
    """Wedge e = corner ``order[e]`` (face * 3 + corner) into ``w_bc``, ``geo`` (see ``G_*``)."""
    for e in range(order.shape[0]):
        f = order[e] // 3
        ca = order[e] % 3
        cb = (ca + 1) % 3
        cc = (ca + 2) % 3
        w_bc[e, 0] = faces[f, cb]
        w_bc[e, 1] = faces[f, cc]
        l_bc, l_ca, l_ab = face_len[f, ca], face_len[f, cb], face_len[f, cc]
        geo[e, G_AB] = l_ab
        geo[e, G_AC] = l_ca
        for side in range(2):
            ln, lk = (l_ca, l_ab) if side == 0 else (l_ab, l_ca)
            col = 2 + 3 * side
            # frame: a at (0, 0), j at (ln, 0), k at (kx, ky > 0); ky = 0 when degenerate
            if ln > 0.0 and face_2a[f] > 0.0:
                geo[e, col] = 0.5 / ln
                geo[e, col + 1] = (lk * lk + ln * ln - l_bc * l_bc) / (2.0 * ln)
                geo[e, col + 2] = face_2a[f] / ln
            else:
                geo[e, col] = 0.0
                geo[e, col + 1] = 0.0
                geo[e, col + 2] = 0.0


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
