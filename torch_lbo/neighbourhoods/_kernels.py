"""Compiled stencil search of the surface neighbourhoods (serial numba, run inside forked workers).

Rings grown over the edge graph from each row's vertex (a breadth-first search), then the k
nearest of the reached vertices, by 3-D distance, whose normals do not oppose the row's.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["stencil_columns"]


@njit(cache=True)
def _stencils(
    indptr, indices, rows, target, max_rings, pos, nrm, k, min_normal_dot, stamp, v, out, dout
):  # pragma: no cover
    n = pos.shape[0]
    queue = np.empty(n, dtype=np.int64)
    dist = np.empty(n, dtype=np.float32)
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
        # the k nearest admissible candidates, float32 squared distance, ties by index
        px, py, pz = pos[x, 0], pos[x, 1], pos[x, 2]
        nx, ny, nz = nrm[x, 0], nrm[x, 1], nrm[x, 2]
        for h in range(tail):
            w = queue[h]
            dx, dy, dz = pos[w, 0] - px, pos[w, 1] - py, pos[w, 2] - pz
            if w == x:
                dist[h] = -1.0
            elif nrm[w, 0] * nx + nrm[w, 1] * ny + nrm[w, 2] * nz > min_normal_dot:
                dist[h] = dx * dx + dy * dy + dz * dz
            else:
                dist[h] = np.inf
        # insertion sort of the candidates by (distance, index)
        for h in range(1, tail):
            dw, w = dist[h], queue[h]
            g = h - 1
            while g >= 0 and (dist[g] > dw or (dist[g] == dw and queue[g] > w)):
                dist[g + 1] = dist[g]
                queue[g + 1] = queue[g]
                g -= 1
            dist[g + 1] = dw
            queue[g + 1] = w
        for j in range(k):
            out[r, j] = queue[j] if j < tail and dist[j] < np.inf else n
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
