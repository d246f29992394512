"""Relaxation of :mod:`torch_lbo.geodesics.dgpc`'s kernels: the heap, one update, saddle windows.

Split out of :mod:`._dgpc_kernels` (module size). Saddles (angle sum > 2 pi) are the
pseudo-sources of their shadows: :func:`_saddle_windows` lays the triangles behind a popped
saddle flat, as a point-source window (MMP style), and offers each vertex it reaches the length
of that straight path (never short).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._dgpc_fans import _through_edge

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
    return _through_edge(ln, kx, ky, sx, -math.sqrt(sy2))


@njit(cache=True, inline="always")
def _relax(
    k, cand, cs, co, src, dist, state, pos, hk, hv, touched, psrc, poff, nt, n, fs, qx, qy, ck, cpk, spk, kx, ky
):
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
    # where k's source lies (its fan angle is worked out when k is popped)
    fs[k, 1] = qx
    fs[k, 2] = qy
    fs[k, 3] = ck
    fs[k, 4] = cpk
    fs[k, 5] = spk
    fs[k, 6] = kx
    fs[k, 7] = ky
    psrc[k] = cs
    if cs != src:  # (the root family never reads its offset)
        poff[k] = co
    return nt, n


# Saddle windows (measured on the steep graph surface, 30 rows): a closed fan whose angle
# sum exceeds 2 pi + 0.005 rad is a saddle (excess 0.002: the same errors, slower; 0.01: max
# 0.047 h instead of 0.038 h); windows go _SADDLE_DEPTH triangles deep (1-2: 0.063 h; 3 and
# deeper: 0.038 h, but that figure is one row's ridge raise, which no window touches: the next change
# found that the other rows' worst values drop with the depth, 8 instead of 3 taking the next
# worst from 0.035 h to 0.029 h, mean 0.0021 -> 0.0016 h, see docs/geodesics-dgpc.md); the cone
# is the shadow (fan angles tha + pi .. tha + tot - pi) widened by _SHADOW_MARGIN rad on each
# side (0: 0.065 h, 0.05: 0.041 h, 0.2 and 0.5: 0.038 h, as the full cone). Last: excess
# 0.003 rad instead of 0.005 (row 7218's worst vertex, +0.025 h, came from a chain of plain
# trilaterations whose exact paths pass 0.05-0.1 h beside saddles of excess 0.003-0.0048 rad;
# graph, 30 / 200 rows, max 0.0254 -> 0.0227 h and 0.0305 h (same), mean 0.00151 -> 0.00127
# and 0.00135 -> 0.00116 h, minima unchanged; 0.002: the same maxima, mean 0.00116 / 0.00107 h
# at ~1.4x the graph's cost per row against ~1.25x for 0.003; the spheres have no saddles).
_SADDLE = 2.0 * math.pi + 0.003
_SADDLE_DEPTH = 8
_SHADOW_MARGIN = 0.2


@njit(cache=True, inline="always")
def _clip(ax, ay, bx, by, xx, xy, yx, yy):
    """Part [t0, t1] of the segment X + t (Y - X), t in [0, 1], inside the cone of A, B (origin)."""
    o = 1.0 if ax * by - ay * bx >= 0.0 else -1.0
    t0, t1 = 0.0, 1.0
    dx, dy = yx - xx, yy - xy
    # o cross(A, P(t)) >= 0 and o cross(P(t), B) >= 0, each linear in t
    for q in range(2):
        if q == 0:
            f0 = o * (ax * xy - ay * xx)
            f1 = o * (ax * dy - ay * dx)
        else:
            f0 = o * (xx * by - xy * bx)
            f1 = o * (dx * by - dy * bx)
        if f1 == 0.0:
            if f0 < 0.0:
                return 1.0, 0.0
        elif f1 > 0.0:
            t0 = max(t0, -f0 / f1)
        else:
            t1 = min(t1, -f0 / f1)
    return t0, t1


@njit(cache=True)
def _saddle_windows(mesh, a, ua, src, dist, state, pos, hk, hv, touched, psrc, poff, nt, n, fs, stk, stv):
    """Saddle a as a pseudo-source of the vertices beyond its one ring (a point-source window).

    From each triangle (a, p, q) of a, the triangles across (p, q) and on are laid flat one
    after the other (up to ``_SADDLE_DEPTH``), keeping the cone of directions from a that
    passes through every edge crossed so far, within a's shadow (see ``_SHADOW_MARGIN``). A vertex
    m inside it gets ua + |a m|: the length of a path on the surface, so it never runs short. It
    stays in the root's family, carrying the direction towards a: as a's own family (offset ua,
    its trilaterations and outward steps) the graph's errors went to -0.045 / +0.107 h.
    ``stk``, ``stv``: the window stack (2 _SADDLE_DEPTH + 4 rows).
    """
    w_ptr, w_bc, w_geo, corner, label, internal, w_fan, vfan = mesh
    tot = vfan[a, 0]
    tha = fs[a, 0]
    if not tha == tha:
        return nt, n
    # the shadow: fan angles tha + pi .. tha + tot - pi, widened by _SHADOW_MARGIN each side
    cen = tha + 0.5 * tot
    hw = 0.5 * tot - math.pi + _SHADOW_MARGIN
    for ew in range(3 * (w_ptr[a + 1] - w_ptr[a])):
        e = w_ptr[a] + ew // 3
        if not w_geo[e, G_KY1] > 0.0:
            continue
        cpv = w_fan[e, 6]
        tau = 1.0 if cpv > 0.0 else -1.0
        php = abs(cpv) - 1.0
        phq = abs(w_fan[e, 9]) - 1.0
        f0, f1 = min(php, phq), max(php, phq)
        c = cen + (ew % 3 - 1) * tot
        g0, g1 = max(f0, c - hw), min(f1, c + hw)
        if not g1 > g0:
            continue
        b0, b1 = tau * (g0 - php), tau * (g1 - php)
        px, qx, qy = w_geo[e, G_AB], w_geo[e, G_KX1], w_geo[e, G_KY1]
        stk[0, 0], stk[0, 1], stk[0, 2], stk[0, 3] = px, 0.0, qx, qy  # U, W
        stk[0, 4], stk[0, 5] = 0.0, 0.0  # Z (the opposite corner)
        # the window: the cone of directions b0 .. b1 from a (angle from a -> p towards q)
        stk[0, 6], stk[0, 7], stk[0, 8], stk[0, 9] = math.cos(b0), math.sin(b0), math.cos(b1), math.sin(b1)
        stv[0, 0], stv[0, 1], stv[0, 2], stv[0, 3] = w_bc[e, 0], w_bc[e, 1], a, 1
        top = 1
        while top > 0:
            top -= 1
            ux, uy, wx, wy, zx, zy, ax, ay, bx, by = stk[top]
            u, w, z, depth = stv[top, 0], stv[top, 1], stv[top, 2], stv[top, 3]
            m = -1
            for e2 in range(w_ptr[u], w_ptr[u + 1]):
                if w_bc[e2, 1] == w and w_bc[e2, 0] != z:
                    side, m = 0, w_bc[e2, 0]
                    break
                if w_bc[e2, 0] == w and w_bc[e2, 1] != z:
                    side, m = 1, w_bc[e2, 1]
                    break
            if m < 0 or m == a:
                continue
            if side == 0:
                mx, my = w_geo[e2, G_KX0], w_geo[e2, G_KY0]
            else:
                mx, my = w_geo[e2, G_KX1], w_geo[e2, G_KY1]
            if not my > 0.0:
                continue
            lx, ly = wx - ux, wy - uy
            ll = math.sqrt(lx * lx + ly * ly)
            e1x, e1y = lx / ll, ly / ll
            e2x, e2y = -e1y, e1x
            if e2x * (zx - ux) + e2y * (zy - uy) > 0.0:
                e2x, e2y = -e2x, -e2y
            gx = ux + mx * e1x + my * e2x
            gy = uy + mx * e1y + my * e2y
            o = ax * by - ay * bx
            fwd = gx * (ax + bx) + gy * (ay + by) > 0.0  # (not the opposite cone)
            if fwd and (ax * gy - ay * gx) * o > 0.0 and (gx * by - gy * bx) * o > 0.0 and state[m] != _FROZEN:
                ck = 3 * side
                # the source in the wedge frame of u (u at 0, w on +x, m above)
                sx = -(ux * e1x + uy * e1y)
                sy = -(ux * e2x + uy * e2y)
                nt, n = _relax(
                    m, ua + math.sqrt(gx * gx + gy * gy), src, 0.0, src, dist, state, pos, hk, hv, touched,
                    psrc, poff, nt, n, fs, sx, sy, w_fan[e2, ck], w_fan[e2, ck + 1], w_fan[e2, ck + 2], mx, my,
                )  # fmt: skip
            if depth >= _SADDLE_DEPTH:
                continue
            for q in range(2):
                if q == 0:
                    xx, xy, yx, yy, xv, yv, zv, zzx, zzy = ux, uy, gx, gy, u, m, w, wx, wy
                else:
                    xx, xy, yx, yy, xv, yv, zv, zzx, zzy = gx, gy, wx, wy, m, w, u, ux, uy
                t0, t1 = _clip(ax, ay, bx, by, xx, xy, yx, yy)
                if not t1 > t0:
                    continue
                c0x, c0y = xx + t0 * (yx - xx), xy + t0 * (yy - xy)
                c1x, c1y = xx + t1 * (yx - xx), xy + t1 * (yy - xy)
                if c0x * (ax + bx) + c0y * (ay + by) <= 0.0 or c1x * (ax + bx) + c1y * (ay + by) <= 0.0:
                    continue
                stk[top, 0], stk[top, 1], stk[top, 2], stk[top, 3] = xx, xy, yx, yy
                stk[top, 4], stk[top, 5] = zzx, zzy
                stk[top, 6], stk[top, 7], stk[top, 8], stk[top, 9] = c0x, c0y, c1x, c1y
                stv[top, 0], stv[top, 1], stv[top, 2], stv[top, 3] = xv, yv, zv, depth + 1
                top += 1
    return nt, n
