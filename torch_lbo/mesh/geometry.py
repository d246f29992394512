"""Per-face and per-vertex geometric quantities of a triangle mesh (NumPy, float64).

All functions take validated arrays (see :func:`torch_lbo.mesh.checks.check_mesh`):
``vertices`` (V, 3) float64 and ``faces`` (F, 3) int64.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

__all__ = [
    "edge_uses",
    "face_areas",
    "mean_edge_lengths",
    "lumped_mass",
    "monomial_exponents",
    "monomials",
    "one_ring_areas",
    "tangent_basis",
    "unique_edges",
    "vertex_components",
    "vertex_normals",
]


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each triangle, shape (F,)."""
    e1 = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    e2 = vertices[faces[:, 2]] - vertices[faces[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def one_ring_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """A(p): total area of the triangles incident to each vertex, shape (V,).

    Eq. (14) of Li, Xu & Zhang (2015) weights vertex p by A(p)/3, the barycentric lumped mass.
    """
    a = face_areas(vertices, faces)
    return np.bincount(faces.ravel(), weights=np.repeat(a, 3), minlength=vertices.shape[0])


def lumped_mass(vertices: np.ndarray, faces: np.ndarray, ring_areas: np.ndarray | None = None) -> np.ndarray:
    """The lumped mass A(p)/3 of every vertex, shape (V,): the quadrature weight of eq. (14) and the M of
    <f, g>_M = sum_p M_p f(p) g(p). ``ring_areas`` (:func:`one_ring_areas`) saves recomputing them."""
    return (one_ring_areas(vertices, faces) if ring_areas is None else ring_areas) / 3.0


def monomial_exponents(degree: int, constant: bool = True) -> np.ndarray:
    """Exponents (a, b) of the monomials u^a v^b of degree <= ``degree`` in tangent coordinates, by degree.

    Shape (n, 2) int64; from degree 0 (the constant) or, with ``constant=False``, from degree 1.
    """
    first = 0 if constant else 1
    return np.array([(d - b, b) for d in range(first, degree + 1) for b in range(d + 1)], dtype=np.int64)


def monomials(u: np.ndarray, v: np.ndarray, expo: np.ndarray) -> np.ndarray:
    """The monomials u^a v^b of ``expo`` (N, 2) (e.g. :func:`monomial_exponents`) at points u, v of
    any shape (...): shape (..., N), by repeated products (integer powers of arrays through ``**``
    cost ~3x more)."""
    top = int(expo.max(initial=0))
    pu, pv = [np.ones_like(u)], [np.ones_like(v)]
    for _ in range(top):
        pu.append(pu[-1] * u)
        pv.append(pv[-1] * v)
    return np.stack([pu[a] * pv[b] for a, b in expo], axis=-1)


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """Undirected edges, shape (E, 2) int64 with ``edges[:, 0] < edges[:, 1]``, in ascending
    order: :func:`edge_uses`' edges."""
    return edge_uses(faces)[0]


def mean_edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """d_x: mean 3-D length of the edges incident to each vertex, shape (V,).

    This is the paper's "local mesh size around x, the average distance between x and its one
    ring neighbor vertices" (Section 5), the d of t = beta * d**gamma.
    """
    e = unique_edges(faces)
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    n = vertices.shape[0]
    total = np.bincount(e.ravel(), weights=np.repeat(length, 2), minlength=n)
    count = np.bincount(e.ravel(), minlength=n)
    return total / np.maximum(count, 1)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals, the area-weighted mean of incident face normals, shape (V, 3).

    Orientation follows the faces' winding (right-hand rule): on a closed mesh whose faces are
    ordered counter-clockwise seen from outside, the normals point outward.
    """
    e1 = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    e2 = vertices[faces[:, 2]] - vertices[faces[:, 0]]
    fn = np.cross(e1, e2)  # length = 2 * area, so the sum is area weighted
    idx = faces.ravel()
    # bincount per coordinate: an order of magnitude faster than np.add.at on large meshes
    n = np.stack(
        [np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=vertices.shape[0]) for c in range(3)], axis=1
    )
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (V, 3) each, orthogonal to the unit normals (V, 3) and to each other:
    e1 = n x (the x axis, or the y axis where |n_x| >= 0.9), normalised; e2 = n x e1."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(normals, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(normals, e1)


def vertex_components(n_vertices: int, faces: np.ndarray) -> np.ndarray:
    """Connected-component label of each vertex (edge connectivity), shape (V,) int64."""
    e = unique_edges(faces)
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    _, labels = connected_components(adj, directed=False)
    return labels.astype(np.int64)


def edge_uses(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every undirected edge (sorted pairs, shape (E, 2), in ascending order) and the number of
    triangles that use it, shape (E,): 1 on a boundary, 2 inside a manifold sheet, 3+ where
    sheets meet (a non-manifold edge)."""
    faces = np.asarray(faces, dtype=np.int64)
    if faces.size == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    a = faces.ravel()  # the directed edges (f0, f1), (f1, f2), (f2, f0), face by face
    b = faces[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    # counted in a sparse matrix: its CSR conversion buckets the edges by their first vertex in
    # linear time and sorts only within each row (the whole function 2.3-2.7x faster than with
    # np.unique of one int64 key per edge at 164k vertices; the same edges in the same order)
    n = int(faces.max()) + 1
    uses = sp.csr_matrix((np.ones(len(lo), dtype=np.int64), (lo, hi)), shape=(n, n))
    uses.sum_duplicates()  # canonical: duplicates summed, column indices sorted within each row
    first = np.repeat(np.arange(n, dtype=np.int64), np.diff(uses.indptr))
    return np.stack([first, uses.indices.astype(np.int64)], axis=1), uses.data


def boundary_vertices(faces: np.ndarray) -> np.ndarray:
    """Indices of the vertices on an edge that only one triangle uses, sorted, shape (B,)."""
    edges, counts = edge_uses(faces)
    return np.unique(edges[counts == 1])
