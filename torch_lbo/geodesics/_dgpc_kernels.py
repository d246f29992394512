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

from ._dgpc_fans import _corner_source, _theta_at_k
from ._dgpc_relax import (
    _FINAL,
    _FROZEN,
    _SADDLE,
    _SADDLE_DEPTH,
    _UNSEEN,
    G_AB,
    G_AC,
    G_I0,
    G_I1,
    G_KX0,
    G_KX1,
    G_KY0,
    G_KY1,
    _relax,
    _saddle_windows,
    _sift_down,
    _sift_up,
    _trilaterate,
)

# The ridge raise, corrected. In a region of positive curvature the geodesics bend
# towards each other, and a vertex's carried source (a point source at its distance, on the
# tangent of its geodesic) overestimates its neighbours sideways; over several raises that bias
# added up to +0.038 h on the steep graph (no ridge there: the exact paths fan out without
# crossing). At a real ridge both sources fit the vertex b behind the edge (a, j); when both
# overestimate it, the raise is lowered by _OVER times that excess (never below the
# trilateration). Graph, 30 / 200 rows, min / max in h: 1.0: -0.013 / +0.025; 0.5: -0.0065 /
# +0.025 and -0.0085 / +0.031; 0.35: -0.0065 / +0.025 and -0.0062 / +0.031 (main -0.0065 /
# +0.038 and -0.0047 / +0.044); 0.25: max +0.032 (30 rows). Only at corners with an angle
# deficit above 0.002 rad (the spheres have none: their rows run main's code, bitwise).
_OVER = 0.35
_CURVED = 2.0 * math.pi - 0.002


@njit(cache=True)
def _behind(mesh, a, j, k, ln, ax, ay, jx, jy, poa, poj, dist, state):
    """How much the sources a and j carry overestimate the vertex b behind the edge (a, j).

    b is the third corner of the triangle across (a, j) from k; s_a = (ax, ay), s_j = (jx, jy)
    in the frame of (a, j, k) (a at (0, 0), j at (ln, 0), k above), offsets poa, poj. Returns
    max(0, min(|b s_a| + poa, |b s_j| + poj) - d(b)); 0 when b is not final or missing.
    """
    w_ptr, w_bc, w_geo = mesh[0], mesh[1], mesh[2]
    for e in range(w_ptr[a], w_ptr[a + 1]):
        if w_bc[e, 0] == j and w_bc[e, 1] != k:
            b, bx, by = w_bc[e, 1], w_geo[e, G_KX1], w_geo[e, G_KY1]
        elif w_bc[e, 1] == j and w_bc[e, 0] != k:
            b, bx, by = w_bc[e, 0], w_geo[e, G_KX0], w_geo[e, G_KY0]
        else:
            continue
        if state[b] != _FINAL:
            return 0.0
        # b lies below the edge in the frame of (a, j, k)
        fa = math.sqrt((bx - ax) ** 2 + (by + ay) ** 2) + poa
        fj = math.sqrt((bx - jx) ** 2 + (by + jy) ** 2) + poj
        return max(0.0, min(fa, fj) - dist[b])
    return 0.0


# parallel=True although nothing in here runs in parallel (no prange, no array expressions: no
# threading-layer call, so the forked, serial path stays safe): Numba's parfor passes make this
# function 4-5x faster (measured 0.47 vs 1.8-2.0 ms per row on the ellipsoid, same run, called
# from a plain Python loop); _balls_block used to get that speed only by accident, and
# _balls_block_serial not at all.
@njit(cache=True, parallel=True)
def _one_ball(mesh, src, radius, reach, dist, state, pos, hk, hv, touched, psrc, poff, fs, out_idx, out_d):
    """Propagate from ``src`` up to ``reach``; write the sorted ball (d <= radius) when it fits.

    The mesh is in the kernel's own vertex order (``src`` too); the ball is written with the
    caller's numbers ``label[v]`` (``internal`` is the inverse map), sorted by them.

    The scratch arrays (V,) come in clean (dist inf, state _UNSEEN) and are left clean.
    Returns the ball's size (written into ``out_idx``/``out_d`` only if <= their length).
    """
    w_ptr, w_bc, w_geo, corner, label, internal, w_fan, vfan = mesh
    nt = 0
    n = 0
    # the window stack of _saddle_windows (its size follows _SADDLE_DEPTH: an edit of
    # _dgpc_relax.py alone leaves Numba's cache of this function stale, so touch this file too;
    # last touched for the saddle threshold _SADDLE)
    stk = np.empty((2 * _SADDLE_DEPTH + 4, 10))
    stv = np.empty((2 * _SADDLE_DEPTH + 4, 4), dtype=np.int64)
    dist[src] = 0.0
    fs[src, 0] = np.nan
    fs[src, 3] = 0.0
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
            ck = 3 * side
            fs[v, 1] = fs[v, 2] = 0.0  # (the source itself, at a of this wedge)
            fs[v, 3], fs[v, 4], fs[v, 5] = w_fan[e, ck], w_fan[e, ck + 1], w_fan[e, ck + 2]
            fs[v, 6], fs[v, 7] = w_geo[e, G_KX0 + 3 * side], w_geo[e, G_KY0 + 3 * side]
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
        # a's fan angle towards its source, from the wedge side that set its distance
        fs[a, 0], fs[a, 1], fs[a, 2] = _theta_at_k(
            fs[a, 3], fs[a, 4], fs[a, 5], vfan[a, 0], vfan[a, 1], vfan[a, 2], fs[a, 6], fs[a, 7], fs[a, 1], fs[a, 2]
        )
        tha, tca, tsa = fs[a, 0], fs[a, 1], fs[a, 2]
        tota, cta, sta = vfan[a, 0], vfan[a, 1], vfan[a, 2]
        psa = psrc[a]
        poa = poff[a] if psa != src else 0.0
        is_corner = corner[a]
        if vfan[a, 0] > _SADDLE:
            nt, n = _saddle_windows(
                mesh, a, ua, src, dist, state, pos, hk, hv, touched, psrc, poff, nt, n, fs, stk, stv
            )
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
                # fan columns (see fan_columns): k -> a at k, a -> j at a, j -> a at j; tau
                # is towards the corner's other edge, i.e. away from k for a and j: negated
                ck, ca, cj = 3 * side, 9 - 3 * side, 3 - 3 * side
                qx = qy = 0.0  # k's source in the frame (Dijkstra: a itself)
                if is_corner:
                    # Dijkstra through a reflex boundary corner: a becomes the
                    # pseudo-source of k (its own family of distances U_a + |a x|)
                    cs, co = a, ua
                else:
                    cs, co = src, 0.0
                if psa != src and ky > 0.0:
                    # a family member's own source (offset poa), outwards only
                    t, fx, fy = _corner_source(
                        tha,
                        tca,
                        tsa,
                        tota,
                        cta,
                        sta,
                        -w_fan[e, ca],
                        w_fan[e, ca + 1],
                        w_fan[e, ca + 2],
                        ua - poa,
                        l_aj,
                        kx,
                        ky,
                        False,
                    )
                    t += poa
                    if ua < t < cand:
                        cand, cs, co, qx, qy = t, psa, poa, fx, fy
                if j != a and j != k and state[j] == _FINAL:
                    if psa != src and psrc[j] == psa and poff[j] == poa:
                        # one pseudo-source's family: trilaterate its virtual source from the
                        # distances to it, in the triangle's plane
                        d, tx, ty = _trilaterate(l_aj, inv2, kx, ky, ua - poa, dist[j] - poa)
                        d += poa
                        fam, fo = psa, poa
                    else:
                        # the root's family (or mixed): from the plain distances
                        d, tx, ty = _trilaterate(l_aj, inv2, kx, ky, ua, dist[j])
                        fam, fo = src, 0.0
                    if d < cand and d < dist[k]:
                        # across a ridge of the distance (a and j reached from two different
                        # unfoldings) the trilaterated source lies between the two and runs
                        # short: the distance is then the lesser of those from the sources a
                        # and j carry themselves (only when both are known and valid). Not
                        # inlined: inlined, the propagation ran 1.5x slower (same run)
                        ta, ax, ay = _corner_source(
                        tha, tca, tsa, tota, cta, sta,
                            -w_fan[e, ca], w_fan[e, ca + 1], w_fan[e, ca + 2], ua - poa, l_aj, kx, ky, False,
                        )  # fmt: skip
                        ta += poa
                        if d * (1.0 + 1e-9) < ta < np.inf:  # (else min(ta, tj) <= d: no raise)
                            psj = psrc[j]
                            poj = poff[j] if psj != src else 0.0
                            tj, jx, jy = _corner_source(
                                fs[j, 0], fs[j, 1], fs[j, 2], vfan[j, 0], vfan[j, 1], vfan[j, 2],
                                -w_fan[e, cj], w_fan[e, cj + 1], w_fan[e, cj + 2], dist[j] - poj, l_aj, kx, ky, True,
                            )  # fmt: skip
                            tj += poj
                            if d < tj < np.inf:
                                # (corrected when both sources overestimate b: see _OVER)
                                over = 0.0
                                if 0.0 < tota < _CURVED or 0.0 < vfan[j, 0] < _CURVED:
                                    over = _behind(mesh, a, j, k, l_aj, ax, ay, jx, jy, poa, poj, dist, state)
                                if ta <= tj:
                                    d, tx, ty, fam, fo = max(d, ta - _OVER * over), ax, ay, psa, poa
                                else:
                                    d, tx, ty, fam, fo = max(d, tj - _OVER * over), jx, jy, psj, poj
                    if d < cand:
                        cand, cs, co, qx, qy = d, fam, fo, tx, ty
                nt, n = _relax(
                    k,
                    cand,
                    cs,
                    co,
                    src,
                    dist,
                    state,
                    pos,
                    hk,
                    hv,
                    touched,
                    psrc,
                    poff,
                    nt,
                    n,
                    fs,
                    qx,
                    qy,
                    w_fan[e, ck],
                    w_fan[e, ck + 1],
                    w_fan[e, ck + 2],
                    kx,
                    ky,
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


@njit(cache=True)
def _worker_rows(mesh, sources, radii, margin, cap, scratch, w, out_idx, out_d, sizes):
    """Rows w, w + workers, ... of a block, each from worker w's clean scratch."""
    dist, state, pos, hk, hv, touched, psrc, poff, fs = scratch
    nw = dist.shape[0]
    for i in range(w, sources.shape[0], nw):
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
            fs[w],
            out_idx[lo : lo + cap],
            out_d[lo : lo + cap],
        )


@njit(cache=True, parallel=True)
def _balls_block(mesh, sources, radii, margin, cap, scratch, out_idx, out_d, sizes):
    """Balls of ``sources`` into a (rows x cap) slab; ``scratch`` holds (workers, V) arrays.

    Worker w takes rows w, w + workers, ...: each row is computed by one thread from clean
    scratch, so the result does not depend on the number of workers.
    """
    for w in prange(scratch[0].shape[0]):
        _worker_rows(mesh, sources, radii, margin, cap, scratch, w, out_idx, out_d, sizes)


@njit(cache=True)
def _balls_block_serial(mesh, sources, radii, margin, cap, scratch, out_idx, out_d, sizes):
    """:func:`_balls_block` without the threading layer (threads == 1, forked workers).

    Numba's OpenMP layer aborts a forked child that touches it once the parent has started its
    threads; this version never does. Same row code, so bitwise the same results.
    """
    for w in range(scratch[0].shape[0]):
        _worker_rows(mesh, sources, radii, margin, cap, scratch, w, out_idx, out_d, sizes)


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
