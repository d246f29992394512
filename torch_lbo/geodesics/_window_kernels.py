"""Compiled kernels of :mod:`torch_lbo.geodesics.windows`: exact Chen-Han window propagation.

See the docstring of :mod:`torch_lbo.geodesics.windows` for the algorithm. The mesh comes in as
one record of 8 float64 per halfedge (one cache line; :func:`halfedge_records`), so that a
window's propagation reads its face from three adjacent lines and its neighbour from one.

Frame of a halfedge h = 3 f + i of face f (corners u = faces[f, i], w = faces[f, i + 1],
c = faces[f, i + 2]): u at (0, 0), w at (L, 0), c at (cx, cy) with cy > 0 (cy = 0: degenerate).
A window on h is an interval [b0, b1] of the edge u -> w through which straight lines from
the image source I = (ix, iy), iy <= 0, enter f; sigma is the length of the path from the
source to I (0 for the source itself, d(p) for a pseudo-source p).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# Columns of the halfedge records (3F, 8) float64.
H_LEN, H_CX, H_CY, H_U, H_W, H_C, H_TWIN = range(7)
# H_TWIN: the halfedge of the other face on this edge; NO_TWIN on a boundary edge, MANY_TWINS
# on a non-manifold edge (then the twins are listed in the CSR arrays tw_ptr / tw_idx).
NO_TWIN = -1.0
MANY_TWINS = -2.0


@njit(cache=True)
def fill_records(faces, vertices, twin_count, twin_first, rec):
    """Records of every halfedge (see the ``H_*`` columns): lengths and frames from positions."""
    for fa in range(faces.shape[0]):
        for i in range(3):
            u, w, c = faces[fa, i], faces[fa, (i + 1) % 3], faces[fa, (i + 2) % 3]
            l_uw = math.sqrt(((vertices[w] - vertices[u]) ** 2).sum())
            l_uc = math.sqrt(((vertices[c] - vertices[u]) ** 2).sum())
            l_wc = math.sqrt(((vertices[c] - vertices[w]) ** 2).sum())
            h = 3 * fa + i
            rec[h, H_LEN] = l_uw
            cx = cy = 0.0
            if l_uw > 0.0:
                cx = (l_uw * l_uw + l_uc * l_uc - l_wc * l_wc) / (2.0 * l_uw)
                cy = math.sqrt(max(l_uc * l_uc - cx * cx, 0.0))
            rec[h, H_CX] = cx
            rec[h, H_CY] = cy
            rec[h, H_U] = u
            rec[h, H_W] = w
            rec[h, H_C] = c
            n = twin_count[h]
            rec[h, H_TWIN] = NO_TWIN if n == 0 else (twin_first[h] if n == 1 else MANY_TWINS)
            rec[h, 7] = 0.0


# Margin (rad) of the cone of continuations at a pseudo-source: rounding only (the cone's
# edges, at exactly pi, are the straight lines past p, which the windows beside p carry anyway).
_CONE_MARGIN = 1e-7


@njit(cache=True)
def _fan_to_edge(g, f_u, f_w, at_u, big, ix, iy):
    """Where the direction of fan angle g from p (at I = (ix, iy)) meets the edge y = 0.

    The edge runs from (0, 0) to (big, 0) in the twin's frame, u at its start when ``at_u``;
    f_u, f_w: the fan angles at p of its directions towards u and w.
    """
    alpha = abs(f_w - f_u)
    if not alpha > 0.0:
        return 0.0 if at_u else big
    tau = min(max(abs(g - f_u), 0.0), alpha)
    ux, wx = (0.0, big) if at_u else (big, 0.0)
    eu_x, eu_y = ux - ix, -iy
    ew_x, ew_y = wx - ix, -iy
    nu, nw_ = _hy(eu_x, eu_y), _hy(ew_x, ew_y)
    a, b = math.sin(alpha - tau) / nu, math.sin(tau) / nw_
    dx, dy = a * eu_x + b * ew_x, a * eu_y + b * ew_y
    if not dy > 0.0:
        return ux
    return min(max(ix + dx * (-iy / dy), 0.0), big)


@njit(cache=True)
def _hy(a, b):
    return math.sqrt(a * a + b * b)


@njit(cache=True)
def _push(hk, hid, n, key, ident):
    """Push (key, ident) on the binary min-heap of n entries (capacity checked by the caller)."""
    p = n
    while p > 0:
        par = (p - 1) >> 1
        if hk[par] <= key:
            break
        hk[p] = hk[par]
        hid[p] = hid[par]
        p = par
    hk[p] = key
    hid[p] = ident


@njit(cache=True)
def _pop(hk, hid, n):
    """Remove the root of the heap of n >= 1 entries (the caller decrements n)."""
    n -= 1
    key, ident = hk[n], hid[n]
    p = 0
    while True:
        c = 2 * p + 1
        if c >= n:
            break
        if c + 1 < n and hk[c + 1] < hk[c]:
            c += 1
        if hk[c] >= key:
            break
        hk[p] = hk[c]
        hid[p] = hid[c]
        p = c
    if n > 0:
        hk[p] = key
        hid[p] = ident


@njit(cache=True)
def _grow_heap(hk, hid):
    hk2 = np.empty(2 * hk.shape[0])
    hid2 = np.empty(2 * hk.shape[0], np.int64)
    hk2[: hk.shape[0]] = hk
    hid2[: hk.shape[0]] = hid
    return hk2, hid2


@njit(cache=True)
def _grow_windows(w_he, w_g):
    w_he2 = np.empty(2 * w_he.shape[0], np.int64)
    w_g2 = np.empty((2 * w_he.shape[0], 5))
    w_he2[: w_he.shape[0]] = w_he
    w_g2[: w_he.shape[0]] = w_g
    return w_he2, w_g2


@njit(cache=True)
def _add_window(w_he, w_g, hk, hid, n, nw, t, x0, x1, ix, iy, sig, key):
    """Store window ``nw`` (halfedge t, interval, image, sigma) and push it with its key.

    Returns the arrays, grown when full; the caller counts ``n`` and ``nw`` up by one.
    """
    if nw >= w_he.shape[0]:
        w_he, w_g = _grow_windows(w_he, w_g)
    if n >= hk.shape[0]:
        hk, hid = _grow_heap(hk, hid)
    w_he[nw] = t
    w_g[nw, 0], w_g[nw, 1], w_g[nw, 2], w_g[nw, 3], w_g[nw, 4] = x0, x1, ix, iy, sig
    _push(hk, hid, n, key, nw)
    return w_he, w_g, hk, hid


@njit(cache=True)
def _add_source(hk, hid, n, key, vertex):
    """Push the pseudo-source event of ``vertex`` at its distance; returns the (grown) heap."""
    if n >= hk.shape[0]:
        hk, hid = _grow_heap(hk, hid)
    _push(hk, hid, n, key, -1 - vertex)
    return hk, hid


@njit(cache=True)
def exact_ball(mesh, src, radius, dist, done, best_he, best_x, back, touched):
    """Exact distances from ``src`` to every vertex within ``radius`` (polyhedral geodesics).

    ``dist`` (V,) comes in all inf, ``done`` all False; on return dist holds the distances of
    the vertices ``touched[:nt]`` (some beyond ``radius``), which the caller resets. ``back``:
    the fan angle at each reached vertex of the direction its best path arrives from. Returns
    (nt, windows created).
    """
    rec, tw_ptr, tw_idx, vo_ptr, vo_he, pseudo, phi, total = mesh
    cap = 1024
    w_he = np.empty(cap, np.int64)
    w_g = np.empty((cap, 5))  # b0, b1, ix, iy, sigma
    hk = np.empty(cap)
    hid = np.empty(cap, np.int64)  # >= 0: a window; < 0: the pseudo-source vertex -1 - id
    nw = 0
    nt = 1
    dist[src] = 0.0
    best_he[src] = -1
    touched[0] = src
    hk[0] = 0.0
    hid[0] = -1 - src
    n = 1
    while n > 0:
        key = hk[0]
        ident = hid[0]
        if key > radius:
            break
        _pop(hk, hid, n)
        n -= 1
        if ident < 0:
            # a (pseudo-)source p: windows over the far edge of each of its faces, from p
            p = -1 - ident
            if done[p] or key > dist[p]:
                continue
            done[p] = True
            sig = dist[p]
            # a shortest path through p turns by at least pi on both sides: it goes on only
            # into the cone of fan angles back + pi .. back + total - pi (the excess of a
            # saddle wide), so only the directions in it get windows (all of them at the
            # source, and at boundary and non-manifold vertices, whose fans are not closed)
            tot = total[p]
            cone = p != src and tot > 0.0
            c_lo = back[p] + math.pi - _CONE_MARGIN
            c_hi = back[p] + tot - math.pi + _CONE_MARGIN
            for q in range(vo_ptr[p], vo_ptr[p + 1]):
                h = vo_he[q]
                base = h - h % 3
                fa, i = h // 3, h % 3
                u, w = int(rec[h, H_U]), int(rec[h, H_W])
                l_pu = rec[base + (h + 2) % 3, H_LEN]  # the halfedge p -> u
                l_wp = rec[base + (h + 1) % 3, H_LEN]  # w -> p
                for side in range(2):
                    x = u if side == 0 else w
                    val = sig + (l_pu if side == 0 else l_wp)
                    if val < dist[x]:
                        if dist[x] == np.inf:
                            touched[nt] = x
                            nt += 1
                        dist[x] = val
                        best_he[x] = -1
                        # it arrives along the edge from p (corner i: edges to i + 1, i + 2)
                        back[x] = phi[fa, i, 1] if side == 0 else phi[fa, (i + 1) % 3, 0]
                        if pseudo[x] and val <= radius:
                            hk, hid = _add_source(hk, hid, n, val, x)
                            n += 1
                big = rec[h, H_LEN]
                if not big > 0.0 or rec[h, H_TWIN] == NO_TWIN:
                    continue
                pc = (i + 2) % 3  # p's corner: its edges to u (phi[.., 0]) and to w ([.., 1])
                f_u, f_w = phi[fa, pc, 0], phi[fa, pc, 1]
                tw = int(rec[h, H_TWIN])
                lo, hi = (tw, tw + 1) if tw >= 0 else (tw_ptr[h], tw_ptr[h + 1])
                for q2 in range(lo, hi):
                    t = q2 if tw >= 0 else tw_idx[q2]
                    at_u = int(rec[t, H_U]) == u
                    da, db = (l_pu, l_wp) if at_u else (l_wp, l_pu)
                    ix = (big * big + da * da - db * db) / (2.0 * big)
                    iy = -math.sqrt(max(da * da - ix * ix, 0.0))
                    for k in range(-1, 2):
                        if cone:
                            g0 = max(min(f_u, f_w), c_lo + k * tot)
                            g1 = min(max(f_u, f_w), c_hi + k * tot)
                            if not g1 >= g0:
                                continue
                            x0 = _fan_to_edge(g0, f_u, f_w, at_u, big, ix, iy)
                            x1 = _fan_to_edge(g1, f_u, f_w, at_u, big, ix, iy)
                            x0, x1 = min(x0, x1), max(x0, x1)
                        elif k == 0:
                            x0, x1 = 0.0, big
                        else:
                            continue
                        k2 = sig + (-iy if x0 <= ix <= x1 else min(_hy(ix - x0, iy), _hy(ix - x1, iy)))
                        if k2 > radius:
                            continue
                        w_he, w_g, hk, hid = _add_window(w_he, w_g, hk, hid, n, nw, t, x0, x1, ix, iy, sig, k2)
                        n += 1
                        nw += 1
            continue
        # a window: propagate it through its face
        h = w_he[ident]
        b0, b1, ix, iy, sig = w_g[ident, 0], w_g[ident, 1], w_g[ident, 2], w_g[ident, 3], w_g[ident, 4]
        L, cx, cy = rec[h, H_LEN], rec[h, H_CX], rec[h, H_CY]
        u, w, c = int(rec[h, H_U]), int(rec[h, H_W]), int(rec[h, H_C])
        tol = 1e-12 * (sig + L)
        # ICH filters: drop the window when a path through u, w or c is shorter on all of its
        # interval (then so is every path that continues through it). Through u: the window's
        # excess over d(u) + |u x| does not grow with x, so its value at b1 decides; through w
        # likewise at b0; through c: bounded by the extremes over the interval
        if dist[u] + b1 < sig + _hy(b1 - ix, iy) - tol:
            continue
        if dist[w] + (L - b0) < sig + _hy(b0 - ix, iy) - tol:
            continue
        if dist[c] + max(_hy(cx - b0, cy), _hy(cx - b1, cy)) < key - tol:
            continue
        if not cy - iy > 0.0:
            continue  # (I on the line of a degenerate face's edge)
        # where the line from I through c crosses the edge (a degenerate face, cy = 0: at c)
        xc = ix + (cx - ix) * (-iy) / (cy - iy)
        val = sig + _hy(cx - ix, cy - iy)
        # angular tolerance 1e-10 (of the distance from I), for the lines through vertices
        eps = 1e-10 * (L + val - sig)
        clip_lo, clip_hi = -np.inf, np.inf
        if b0 - eps <= xc <= b1 + eps and val < dist[c]:
            if dist[c] == np.inf:
                touched[nt] = c
                nt += 1
            dist[c] = val
            best_he[c] = h
            best_x[c] = xc
            # the fan angle of c -> I: from c -> u by the angle between them, towards c -> w
            ci = (h % 3 + 2) % 3
            tau = math.atan2(abs(cx * (iy - cy) - cy * (ix - cx)), -cx * (ix - cx) - cy * (iy - cy))
            f_cu, f_cw = phi[h // 3, ci, 0], phi[h // 3, ci, 1]
            back[c] = f_cu + tau if f_cw >= f_cu else f_cu - tau
            if pseudo[c] and val <= radius:
                hk, hid = _add_source(hk, hid, n, val, c)
                n += 1
        elif val > dist[c] + tol and best_he[c] == h:
            # one angle, one split (Xin & Wang): c's best path so far is the segment from x* on
            # this edge to c; the lines of this window that cross it are longer than it there
            # (|I z| + |z c| >= |I c| > d(c)), so they are cut off
            if xc < best_x[c]:
                clip_lo = best_x[c]
            else:
                clip_hi = best_x[c]
        base = h - h % 3
        for side in range(2):
            if side == 0:  # the part left of the line through c, onto the edge c -> u
                x0, x1 = b0, min(b1, xc, clip_hi)
                hh = base + (h + 2) % 3
                px, py, qx, qy = cx, cy, 0.0, 0.0
                pv = c
            else:  # the part right of it, onto w -> c
                x0, x1 = max(b0, xc, clip_lo), b1
                hh = base + (h + 1) % 3
                px, py, qx, qy = L, 0.0, cx, cy
                pv = w
            if not x1 - x0 > eps:
                continue
            lt = rec[hh, H_LEN]
            if not lt > 0.0 or rec[hh, H_TWIN] == NO_TWIN:
                continue
            tw = int(rec[hh, H_TWIN])
            lo, hi = (tw, tw + 1) if tw >= 0 else (tw_ptr[hh], tw_ptr[hh + 1])
            for q2 in range(lo, hi):
                t = q2 if tw >= 0 else tw_idx[q2]
                # the frame of t: its start o, x along the edge, I below (I lies on this face's
                # side of the line; so does z, except in a degenerate face, where z is on it)
                if int(rec[t, H_U]) == pv:
                    ox, oy, ex, ey = px, py, (qx - px) / lt, (qy - py) / lt
                else:
                    ox, oy, ex, ey = qx, qy, (px - qx) / lt, (py - qy) / lt
                nx, ny = -ey, ex
                rx, ry = ix - ox, iy - oy
                if nx * rx + ny * ry > 0.0:
                    nx, ny = -nx, -ny
                jx = rx * ex + ry * ey
                jy = rx * nx + ry * ny
                cr_i = ex * ry - ey * rx
                # the lines from I through (x0, 0) and (x1, 0) meet the new edge at t0, t1
                t0 = t1 = 0.0
                for s2 in range(2):
                    dx, dy = (x0 if s2 == 0 else x1) - ix, -iy
                    den = ex * dy - ey * dx
                    tp = jx if den == 0.0 else (rx - cr_i / den * dx) * ex + (ry - cr_i / den * dy) * ey
                    tp = min(max(tp, 0.0), lt)
                    if s2 == 0:
                        t0 = tp
                    else:
                        t1 = tp
                if t0 > t1:
                    t0, t1 = t1, t0
                if not t1 - t0 > 1e-10 * lt:
                    continue
                k2 = sig + (-jy if t0 <= jx <= t1 else min(_hy(jx - t0, jy), _hy(jx - t1, jy)))
                if k2 > radius:
                    continue
                s0, s1 = int(rec[t, H_U]), int(rec[t, H_W])
                if dist[s0] + t1 < sig + _hy(t1 - jx, jy) - tol:
                    continue
                if dist[s1] + (lt - t0) < sig + _hy(t0 - jx, jy) - tol:
                    continue
                w_he, w_g, hk, hid = _add_window(w_he, w_g, hk, hid, n, nw, t, t0, t1, jx, jy, sig, k2)
                n += 1
                nw += 1
    return nt, nw


@njit(cache=True)
def _worker_rows(mesh, sources, radii, rows, cap, scratch, w, out_idx, out_d, sizes):
    """Rows ``rows[w], rows[w + workers], ...`` into their slots of the slab, from clean scratch."""
    dist, done, best_he, best_x, back, touched = scratch
    nw_ = dist.shape[0]
    for q in range(w, rows.shape[0], nw_):
        i = rows[q]
        lo = q * cap
        nt, _ = exact_ball(mesh, sources[i], radii[i], dist[w], done[w], best_he[w], best_x[w], back[w], touched[w])
        m = 0
        for t in range(nt):
            v = touched[w, t]
            if dist[w, v] <= radii[i]:
                if m < cap:
                    out_idx[lo + m] = v
                m += 1
        if m <= cap:
            out_idx[lo : lo + m].sort()
            for k in range(m):
                out_d[lo + k] = dist[w, out_idx[lo + k]]
        sizes[q] = m
        for t in range(nt):
            v = touched[w, t]
            dist[w, v] = np.inf
            done[w, v] = False


@njit(cache=True, parallel=True)
def balls_block(mesh, sources, radii, rows, cap, scratch, out_idx, out_d, sizes):
    """The balls of ``sources[rows]`` into a (len(rows) x cap) slab, over the workers of scratch."""
    for w in prange(scratch[0].shape[0]):
        _worker_rows(mesh, sources, radii, rows, cap, scratch, w, out_idx, out_d, sizes)


@njit(cache=True)
def balls_block_serial(mesh, sources, radii, rows, cap, scratch, out_idx, out_d, sizes):
    """:func:`balls_block` without the threading layer (forked workers); bitwise the same."""
    for w in range(scratch[0].shape[0]):
        _worker_rows(mesh, sources, radii, rows, cap, scratch, w, out_idx, out_d, sizes)
