"""What a mesh is made of: the facts :func:`describe_mesh` reports (and ``torch-lbo check`` prints).

Components, boundary loops, non-manifold edges and vertices, orientation, degenerate, duplicate
faces and unreferenced vertices, each with its first instance, from plain NumPy passes over the
arrays (no operator is built). The per-face and per-vertex masks are shared with
:func:`torch_lbo.mesh.loading.load_mesh`, which drops or undoes what they find.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .checks import check_arrays
from .geometry import edge_uses

__all__ = ["MeshReport", "bad_edges", "describe_mesh", "face_defects", "vertex_fans"]


def face_defects(faces: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masks (over ``faces``) of repeated-index, zero-area (as check_mesh judges) and duplicate faces
    (every copy of a triangle but the first, among the faces that are neither of the others)."""
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    e1 = pos[faces[:, 1]] - pos[faces[:, 0]]
    e2 = pos[faces[:, 2]] - pos[faces[:, 0]]
    double_area = np.linalg.norm(np.cross(e1, e2), axis=1)
    flat = ~repeated & (double_area <= 1e-12 * np.maximum((e1 * e1).sum(1), (e2 * e2).sum(1)))
    ok = ~(repeated | flat)
    dup = np.zeros(len(faces), dtype=bool)
    idx = np.flatnonzero(ok)
    if idx.size:
        key = np.sort(faces[idx], axis=1)
        n = np.int64(faces.max()) + 1
        if n < 2**21:  # one int64 per triangle: a 1-D sort, an order of magnitude faster
            key = (key[:, 0] * n + key[:, 1]) * n + key[:, 2]
        _, keep = np.unique(key, axis=0, return_index=True)
        dup[idx] = True
        dup[idx[keep]] = False
    return repeated, flat, dup


def bad_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges (sorted pairs) with 3+ faces, and directed edges used by 2+ faces (both in
    ascending order)."""
    d = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    n = np.int64(d.max()) + 1 if d.size else np.int64(1)
    # one int64 key per edge: 1-D sorts, an order of magnitude faster than unique(axis=0)
    u, cu = np.unique(d.min(1) * n + d.max(1), return_counts=True)
    dd, cd = np.unique(d[:, 0] * n + d[:, 1], return_counts=True)
    u, dd = u[cu > 2], dd[cd > 1]
    return np.stack([u // n, u % n], 1), np.stack([dd // n, dd % n], 1)


def vertex_fans(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex, how many edge-connected fans of faces surround it; and each corner's fan id."""
    nf = len(faces)
    corner_v = faces.ravel()  # corner 3*f + j holds faces[f, j]
    he_a = np.concatenate([3 * np.arange(nf) + j for j in range(3)])  # half-edge from corner j to j+1
    he_b = np.concatenate([3 * np.arange(nf) + (j + 1) % 3 for j in range(3)])
    va, vb = corner_v[he_a], corner_v[he_b]
    swap = va > vb
    lo_c, hi_c = np.where(swap, he_b, he_a), np.where(swap, he_a, he_b)  # corners of the smaller/larger vertex
    key = np.minimum(va, vb) * np.int64(n) + np.maximum(va, vb)
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    i, j = order[:-1][same], order[1:][same]
    rows = np.concatenate([lo_c[i], hi_c[i]])
    cols = np.concatenate([lo_c[j], hi_c[j]])
    g = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * nf, 3 * nf))
    _, comp = connected_components(g, directed=False)
    pairs = np.unique(np.stack([corner_v, comp], axis=1), axis=0)
    return np.bincount(pairs[:, 0], minlength=n), comp


@dataclass
class MeshReport:
    """The facts of one mesh (vertex and face indices are the arrays' own).

    Attributes
    ----------
    n_vertices, n_faces : int
    components : int, connected components of the faces (through shared edges or vertices)
    boundary_loops : int, connected chains of boundary edges (edges of one triangle)
    boundary_edges : int
    non_manifold_edges : (N, 2) int64, edges of 3 or more triangles; ``non_manifold_edge_uses`` (N,)
    non_manifold_vertices : (M,) int64, vertices whose faces form two or more fans joined only at
        the vertex (bowties); the vertices of non-manifold edges are listed by their edges
    misoriented_edges : (K, 2) int64, directed edges that two triangles traverse the same way (on
        edges of exactly two triangles): the winding flips there
    repeated_index_faces, zero_area_faces, duplicate_faces : int64 face indices (a duplicate is
        every copy of a triangle but its first)
    unreferenced_vertices : int64 vertex indices
    """

    n_vertices: int
    n_faces: int
    components: int
    boundary_loops: int
    boundary_edges: int
    non_manifold_edges: np.ndarray
    non_manifold_edge_uses: np.ndarray
    non_manifold_vertices: np.ndarray
    misoriented_edges: np.ndarray
    repeated_index_faces: np.ndarray
    zero_area_faces: np.ndarray
    duplicate_faces: np.ndarray
    unreferenced_vertices: np.ndarray

    @property
    def consistently_oriented(self) -> bool:
        """Every edge of two triangles is traversed once each way (edges of 3+ are not counted)."""
        return len(self.misoriented_edges) == 0


def describe_mesh(vertices, faces) -> MeshReport:
    """The facts of a mesh (see :class:`MeshReport`), from arrays that pass
    :func:`torch_lbo.mesh.checks.check_arrays` (shapes, dtypes, finite, indices in range).

    Degenerate and duplicate faces, unreferenced vertices are reported, not refused: this is a
    diagnosis of the input, where :func:`torch_lbo.mesh.checks.check_mesh` is the door.
    """
    v, f = check_arrays(vertices, faces)
    n = len(v)
    repeated, flat, dup = face_defects(f, v)
    used = np.zeros(n, dtype=bool)
    used[f.ravel()] = True
    good = ~repeated  # a face repeating an index has no edges, fan structure or orientation of its own
    edges, uses = edge_uses(f[good])
    adjacency = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    labels = connected_components(adjacency, directed=False)[1]
    boundary = edges[uses == 1]
    if len(boundary):
        inside = np.unique(boundary)
        local = np.searchsorted(inside, boundary)
        graph = sp.coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(len(inside),) * 2)
        loops = int(connected_components(graph, directed=False)[0])
    else:
        loops = 0
    fans = vertex_fans(f[good], n)[0] if good.any() else np.zeros(n, dtype=np.int64)
    nm_edges, misoriented = bad_edges(f[good]) if good.any() else (np.zeros((0, 2), np.int64),) * 2
    on_nm = {tuple(e) for e in nm_edges.tolist()}
    misoriented = np.asarray(
        [e for e in misoriented.tolist() if tuple(sorted(e)) not in on_nm], dtype=np.int64
    ).reshape(-1, 2)
    nm_mask = uses > 2
    return MeshReport(
        n_vertices=n,
        n_faces=len(f),
        components=len(np.unique(labels[used])),
        boundary_loops=loops,
        boundary_edges=len(boundary),
        non_manifold_edges=edges[nm_mask],
        non_manifold_edge_uses=uses[nm_mask],
        non_manifold_vertices=np.flatnonzero(fans > 1),
        misoriented_edges=misoriented,
        repeated_index_faces=np.flatnonzero(repeated),
        zero_area_faces=np.flatnonzero(flat),
        duplicate_faces=np.flatnonzero(dup),
        unreferenced_vertices=np.flatnonzero(~used),
    )
