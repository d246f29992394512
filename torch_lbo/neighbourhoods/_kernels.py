"""Compiled stencil search of the surface neighbourhoods (serial numba, run inside forked workers).

Rings grown over the edge graph from each row's vertex (a breadth-first search), then the k
nearest of the reached vertices, by 3-D distance, whose normals do not oppose the row's; and the
farthest-point sampling that spreads a stencil over a set of candidates (the curvature scale's
stencils, :mod:`torch_lbo.fit.scale`, and the balanced stencils of singular rows).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["farthest_points", "stencil_columns"]


@njit(cache=True)
def _stencils(
    indptr, indices, rows, target, max_rings, pos, nrm, k, min_normal_dot, stamp, v, out, dout
):  # pragma: no cover
    n = pos.shape[0]
    queue = np.empty(n, dtype=np.int64)
    top_d = np.empty(k, dtype=np.float32)
    top_i = np.empty(k, dtype=np.int64)
    for r in range(rows.shape[0]):
        x = rows[r]
        # rings over the edge graph (the adjacency holds self loops: ring 1 is x and its neighbours)
        queue[0] = x
        stamp[x] = r
        start, tail, prev = 0, 1, -1
        for ring in range(1, max_rings + 1):
            end = tail
            for h in range(start, end):
                u = queue[h]
                for e in range(indptr[u], indptr[u + 1]):
                    w = indices[e]
                    if stamp[w] != r:
                        stamp[w] = r
                        queue[tail] = w
                        tail += 1
            start = end
            if tail >= target or tail == prev or ring == max_rings:
                break
            prev = tail
        # the k nearest admissible candidates, float32 squared distance, ties by index: a sorted
        # top-k list that each candidate enters only if it beats the k-th (the same k as sorting
        # all ~2-4 k candidates, whose insertion sort was most of this kernel's time)
        px, py, pz = pos[x, 0], pos[x, 1], pos[x, 2]
        nx, ny, nz = nrm[x, 0], nrm[x, 1], nrm[x, 2]
        m = 0
        for h in range(tail):
            w = queue[h]
            if w == x:
                dw = np.float32(-1.0)
            elif nrm[w, 0] * nx + nrm[w, 1] * ny + nrm[w, 2] * nz > min_normal_dot:
                dx, dy, dz = pos[w, 0] - px, pos[w, 1] - py, pos[w, 2] - pz
                dw = dx * dx + dy * dy + dz * dz
            else:
                continue  # an opposing normal: never in the stencil
            if m == k and (top_d[k - 1] < dw or (top_d[k - 1] == dw and top_i[k - 1] < w)):
                continue
            g = m - 1 if m < k else k - 2
            while g >= 0 and (top_d[g] > dw or (top_d[g] == dw and top_i[g] > w)):
                top_d[g + 1] = top_d[g]
                top_i[g + 1] = top_i[g]
                g -= 1
            top_d[g + 1] = dw
            top_i[g + 1] = w
            if m < k:
                m += 1
        for j in range(k):
            out[r, j] = top_i[j] if j < m else n
        out[r].sort()
        for j in range(k):  # float64 distances of the kept ones (inf in empty slots)
            w = out[r, j]
            if w < n:
                dx, dy, dz = v[w, 0] - v[x, 0], v[w, 1] - v[x, 1], v[w, 2] - v[x, 2]
                dout[r, j] = np.sqrt(dx * dx + dy * dy + dz * dz)
            else:
                dout[r, j] = np.inf
        for h in range(tail):
            stamp[queue[h]] = -1  # the workspace is all -1 again for the next row or call


def stencil_columns(graph, rows: np.ndarray, target: int, max_rings: int, k: int, min_normal_dot: float):
    """(R, k) int64 sorted columns of the k nearest admissible vertices reached by ring growth
    (:func:`torch_lbo.neighbourhoods.surface.surface_neighbours`; ``graph`` its SurfaceGraph), the vertex count
    n marking an empty slot, and (R, k) float64 3-D distances (inf in empty slots)."""
    out = np.empty((rows.size, k), dtype=np.int64)
    dout = np.empty((rows.size, k))
    adj = graph.adjacency
    _stencils(
        adj.indptr,
        adj.indices,
        np.ascontiguousarray(rows, dtype=np.int64),
        int(target),
        int(max_rings),
        graph.pos32,
        graph.nrm32,
        int(k),
        np.float32(min_normal_dot),
        graph.stamp,
        graph.vertices,
        out,
        dout,
    )
    return out, dout


@njit(cache=True)
def farthest_points(pts, inside, m, out):  # pragma: no cover - compiled
    """Per row, ``m`` of the points with ``inside`` chosen by farthest-point sampling, starting at
    the nearest one (the row's own vertex, at 0); their slots in ``out`` (-1 where fewer)."""
    rows, k, _ = pts.shape
    gap = np.empty(k)
    for r in range(rows):
        first, best = -1, np.inf
        for p in range(k):
            if inside[r, p]:
                d = pts[r, p, 0] ** 2 + pts[r, p, 1] ** 2 + pts[r, p, 2] ** 2
                if d < best:
                    first, best = p, d
        for j in range(m):
            out[r, j] = -1
        if first < 0:
            continue
        for p in range(k):
            gap[p] = np.inf if inside[r, p] else -1.0
        cur = first
        for j in range(m):
            out[r, j] = cur
            gap[cur] = -1.0
            far, fd = -1, -1.0
            for p in range(k):
                if gap[p] < 0:
                    continue
                dx = pts[r, p, 0] - pts[r, cur, 0]
                dy = pts[r, p, 1] - pts[r, cur, 1]
                dz = pts[r, p, 2] - pts[r, cur, 2]
                d = dx * dx + dy * dy + dz * dz
                if d < gap[p]:
                    gap[p] = d
                if gap[p] > fd:  # ties: the lowest slot
                    far, fd = p, gap[p]
            if far < 0:
                break
            cur = far
    return out
