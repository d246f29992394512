"""Vertex fans of :mod:`torch_lbo.geodesics.dgpc`: angular positions of the edges around each vertex.

Each vertex carries the direction towards its virtual source as a *fan angle*: the angle around
the vertex, measured through its triangles from one of its edges (the triangles laid out flat
one after the other, so the total is the vertex's angle sum, not 2 pi). A direction found in
one triangle is then brought into any other triangle of the same vertex exactly (a rotation
of the unfolded fan), without projecting between the bent planes of the triangles.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _corner_source(th, tc, ts, tot, ct_, st_, code, cp, sp, dv, ln, kx, ky, at_j):
    """Distance at k from the virtual source carried by corner a (at (0, 0)) or j (at (ln, 0)).

    The corner's fan angle towards its source is ``th`` (NaN: none; ``tc``, ``ts`` its cosine
    and sine), its fan's total angle ``tot`` (> 0 closed, < 0 open, 0 no fan; ``ct_``, ``st_``
    its cosine and sine); ``code``, ``cp``, ``sp`` = tau (phi + 1), cos phi, sin phi of the
    triangle's edge a -> j (j -> a), tau = +1 when the fan angle grows away from k. inf when
    the source is not below the edge or its segment to k misses the edge. No trigonometry.
    """
    if code == 0.0 or tot == 0.0 or not th == th:
        return np.inf, 0.0, 0.0
    tau = 1.0 if code > 0.0 else -1.0
    rel = tau * (th - (abs(code) - 1.0))  # in (-tot, tot)
    cr = tc * cp + ts * sp  # cos(th - phi)
    sr = tau * (ts * cp - tc * sp)  # sin(tau (th - phi))
    if rel < 0.0:
        if tot < 0.0:
            return np.inf, 0.0, 0.0
        rel += tot
        cr, sr = cr * ct_ - sr * st_, sr * ct_ + cr * st_
    if not (0.0 < rel < math.pi):
        return np.inf, 0.0, 0.0
    c = dv * cr
    sx = ln - c if at_j else c
    return _through_edge(ln, kx, ky, sx, -dv * sr)


@njit(cache=True, inline="always")
def _through_edge(ln, kx, ky, sx, sy):
    """(distance from the virtual source s = (sx, sy), sy < 0, to k = (kx, ky), sx, sy), or inf
    when the segment s -> k misses the edge from (0, 0) to (ln, 0)."""
    # the segment from s to k meets y = 0 at x, with x (ky - sy) = sx ky - sy kx
    cross = sx * ky - sy * kx
    if cross < 0.0 or cross > ln * (ky - sy):
        return np.inf, 0.0, 0.0
    dx = kx - sx
    dy = ky - sy
    return math.sqrt(dx * dx + dy * dy), sx, sy


@njit(cache=True, inline="always")
def _atan_pos(y, x):
    """atan2(y, x) for y >= 0 (in [0, pi]) to ~1e-5 rad, without a libm call."""
    ax = abs(x)
    if ax >= y:
        t = y / ax if ax > 0.0 else 0.0
        swap = False
    else:
        t = ax / y
        swap = True
    t2 = t * t
    r = t * (
        0.99997726 + t2 * (-0.33262347 + t2 * (0.19354346 + t2 * (-0.11643287 + t2 * (0.05265332 - t2 * 0.01172120))))
    )
    if swap:
        r = 0.5 * math.pi - r
    return math.pi - r if x < 0.0 else r


@njit(cache=True, inline="always")
def _theta_at_k(code, cp, sp, tot, ct_, st_, kx, ky, sx, sy):
    """Fan angle at k (at (kx, ky)) of the direction to the source (sx, sy), its cos and sin.

    ``code``, ``cp``, ``sp``: tau (phi + 1), cos phi, sin phi of the edge k -> a at k. The angle is
    only used to tell on which side of an edge a direction lies (~1e-5 rad); cos and sin are
    exact. NaN without a fan.
    """
    if code == 0.0 or tot == 0.0:
        return np.nan, 0.0, 0.0
    ux, uy = -kx, -ky
    wx, wy = sx - kx, sy - ky
    cb = ux * wx + uy * wy
    sb = abs(ux * wy - uy * wx)
    nb = math.sqrt(cb * cb + sb * sb)
    if nb > 0.0:
        cb, sb = cb / nb, sb / nb
    else:  # the source is a itself
        cb, sb = 1.0, 0.0
    tau = 1.0 if code > 0.0 else -1.0
    sb *= tau
    th = abs(code) - 1.0 + tau * _atan_pos(abs(sb), cb)
    c, s = cp * cb - sp * sb, sp * cb + cp * sb
    if tot > 0.0:
        if th < 0.0:
            th += tot
            c, s = c * ct_ - s * st_, s * ct_ + c * st_
        elif th >= tot:
            th -= tot
            c, s = c * ct_ + s * st_, s * ct_ - c * st_
    return th, c, s


@njit(cache=True)
def _fill_wedges(faces, face_len, face_2a, order, w_bc, geo):
    """Wedge e = corner ``order[e]`` (face * 3 + corner) into ``w_bc``, ``geo`` (see ``G_*`` in :mod:`._dgpc_kernels`)."""
    for e in range(order.shape[0]):
        f = order[e] // 3
        ca = order[e] % 3
        cb = (ca + 1) % 3
        cc = (ca + 2) % 3
        w_bc[e, 0] = faces[f, cb]
        w_bc[e, 1] = faces[f, cc]
        l_bc, l_ca, l_ab = face_len[f, ca], face_len[f, cb], face_len[f, cc]
        geo[e, 0] = l_ab  # G_AB
        geo[e, 1] = l_ca  # G_AC
        for side in range(2):
            ln, lk = (l_ca, l_ab) if side == 0 else (l_ab, l_ca)
            col = 2 + 3 * side  # G_I0 / G_I1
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
def _fan_angles(faces, face_len, vf_ptr, vf_corner, phi, total):
    """Fan angle of every (face, corner) -> next / previous corner edge; total angle per vertex.

    ``vf_corner`` lists face * 3 + corner grouped by vertex (``vf_ptr`` CSR). Writes
    ``phi[f, c, 0]`` (edge to corner c + 1) and ``phi[f, c, 1]`` (edge to corner c + 2), and
    ``total[v]``: the angle sum of a closed fan, -1 for an open (boundary) fan, 0 when the fan
    is not a single chain of triangles (non-manifold, degenerate): no fan angles there.
    """
    nv = vf_ptr.shape[0] - 1
    dmax = 0
    for v in range(nv):
        dmax = max(dmax, vf_ptr[v + 1] - vf_ptr[v])
    # per-vertex buffers (far corners of each wedge, visited flags), reused
    far = np.empty((dmax, 2), dtype=np.int64)
    seen = np.empty(dmax, dtype=np.bool_)
    for v in range(nv):
        lo, hi = vf_ptr[v], vf_ptr[v + 1]
        m = hi - lo
        total[v] = 0.0
        if m == 0:
            continue
        ok = True
        for q in range(m):
            f, c = vf_corner[lo + q] // 3, vf_corner[lo + q] % 3
            far[q, 0] = faces[f, (c + 1) % 3]
            far[q, 1] = faces[f, (c + 2) % 3]
            seen[q] = False
        # each far vertex must appear in at most two wedges of v
        start = -1
        start_p = -1
        for q in range(m):
            for s in range(2):
                p = far[q, s]
                if p == v:
                    ok = False
                cnt = 0
                for q2 in range(m):
                    if far[q2, 0] == p or far[q2, 1] == p:
                        cnt += 1
                if cnt > 2:
                    ok = False
                if cnt == 1 and start < 0:
                    start, start_p = q, s
        if not ok:
            continue
        closed = start < 0
        if closed:
            start, start_p = 0, 0
        q, s, ang = start, start_p, 0.0
        count = 0
        while True:
            seen[q] = True
            count += 1
            f, c = vf_corner[lo + q] // 3, vf_corner[lo + q] % 3
            # corner angle at v from the edge lengths
            la, lb, lc = face_len[f, c], face_len[f, (c + 1) % 3], face_len[f, (c + 2) % 3]
            den = 2.0 * lb * lc
            cosv = (lb * lb + lc * lc - la * la) / den if den > 0.0 else 1.0
            alpha = math.acos(min(1.0, max(-1.0, cosv)))
            phi[f, c, s] = ang
            phi[f, c, 1 - s] = ang + alpha
            ang += alpha
            nxt = far[q, 1 - s]  # the far vertex at the end of this wedge
            found = -1
            for q2 in range(m):
                if seen[q2]:
                    continue
                if far[q2, 0] == nxt:
                    found, s = q2, 0
                    break
                if far[q2, 1] == nxt:
                    found, s = q2, 1
                    break
            if found < 0:
                break
            q = found
        if count != m:
            continue
        total[v] = ang if closed else -1.0


def fan_columns(faces: np.ndarray, face_len: np.ndarray, order: np.ndarray, nv: int):
    """(3F, 12) float32 fan data of the wedges (in ``order``); (V, 3) total angle, cos, sin.

    For wedge e = (a, b, c), columns 3 q + (0, 1, 2) = tau (phi + 1), cos phi, sin phi, phi
    the fan angle of the edge b -> a at b (q = 0), c -> a at c (q = 1), a -> b (q = 2) and
    a -> c (q = 3) at a; tau = +1 when the fan angle increases from that edge towards the
    corner's other edge. (float32: phi only decides on which side of an edge a direction lies;
    3.4x less memory than float64 in 18 columns, which cost the propagation ~1.3x.)
    """
    nf = len(faces)
    flat = faces.ravel()
    vf_corner = order
    vf_ptr = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=nv), out=vf_ptr[1:])
    phi = np.zeros((nf, 3, 2))
    total = np.zeros(nv)
    _fan_angles(faces, face_len, vf_ptr, vf_corner, phi, total)
    out = np.zeros((len(order), 12), dtype=np.float32)
    _fan_columns(faces, order, phi, np.cos(phi), np.sin(phi), out)
    return out, np.ascontiguousarray(np.stack([total, np.cos(total), np.sin(total)], axis=1))


@njit(cache=True)
def _fan_columns(faces, order, phi, cphi, sphi, out):
    """The (3F, 12) columns of :func:`fan_columns`."""
    for e in range(order.shape[0]):
        f = order[e] // 3
        ca = order[e] % 3
        cb, cc = (ca + 1) % 3, (ca + 2) % 3
        for q in range(4):
            if q == 0:
                cfrom, cto = cb, ca
            elif q == 1:
                cfrom, cto = cc, ca
            elif q == 2:
                cfrom, cto = ca, cb
            else:
                cfrom, cto = ca, cc
            s = 0 if (cfrom + 1) % 3 == cto else 1
            here, other = phi[f, cfrom, s], phi[f, cfrom, 1 - s]
            tau = 1.0 if other >= here else -1.0  # towards the corner's other edge
            out[e, 3 * q] = tau * (here + 1.0)
            out[e, 3 * q + 1] = cphi[f, cfrom, s]
            out[e, 3 * q + 2] = sphi[f, cfrom, s]
