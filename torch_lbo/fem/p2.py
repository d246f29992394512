"""Isoparametric quadratic (P2) elements on the curved triangles: stiffness, mass, vertex quadrature.

Each triangle is mapped from the reference triangle by the quadratic interpolant of its six
nodes (three vertices, three edge nodes on the surface, :mod:`torch_lbo.fem.nodes`), x(xi) =
sum_a N_a(xi) X_a. With J = dx/dxi (3 x 2), the metric G = J^T J and the area element
sqrt(det G),

    K_ab = int grad N_a . G^-1 grad N_b sqrt(det G) dxi,    M_ab = int N_a N_b sqrt(det G) dxi,

by a 7-point rule of degree 5 (Radon), which is exact on flat triangles for both. The pencil
K psi = lambda M psi is the weak form of -Delta psi = lambda psi with the natural (Neumann)
condition on boundaries; its eigenvalues converge as O(h^4) (P2) + O(h^3) (the quadratic
geometry) on smooth surfaces (Demlow, SIAM J. Numer. Anal. 47, 2009).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .nodes import EdgeNodes, edge_nodes

__all__ = ["P2Mesh", "p2_matrices", "p2_mesh", "shape_functions", "vertex_quadrature"]

# Radon's 7-point rule of degree 5 on the reference triangle (area 1/2): barycentric points, weights.
_A1, _B1, _W1 = 0.059715871789770, 0.470142064105115, 0.132394152788506
_A2, _B2, _W2 = 0.797426985353087, 0.101286507323456, 0.125939180544827
_BARY = np.array(
    [
        [1 / 3, 1 / 3, 1 / 3],
        [_A1, _B1, _B1],
        [_B1, _A1, _B1],
        [_B1, _B1, _A1],
        [_A2, _B2, _B2],
        [_B2, _A2, _B2],
        [_B2, _B2, _A2],
    ]
)
_WEIGHTS = 0.5 * np.array([0.225, _W1, _W1, _W1, _W2, _W2, _W2])
# Faces per assembly block: bounds the (block, 7, 6, 6) work arrays (~100 MB).
_BLOCK = 32768


@dataclass
class P2Mesh:
    """The quadratic mesh: ``nodes`` (V + E, 3), the vertices first, then one node per edge;
    ``elements`` (F, 6) node indices [x0, x1, x2, e01, e12, e20]; ``n_vertices`` V;
    ``edges`` the :class:`EdgeNodes` the edge nodes came from."""

    nodes: np.ndarray
    elements: np.ndarray
    n_vertices: int
    edges: EdgeNodes


def p2_mesh(vertices: np.ndarray, faces: np.ndarray, nodes: EdgeNodes | None = None) -> P2Mesh:
    """The six-node elements of a checked mesh (edge nodes from :func:`edge_nodes` when None)."""
    nodes = edge_nodes(vertices, faces) if nodes is None else nodes
    n = vertices.shape[0]
    edges = nodes.edges
    key = edges[:, 0] * n + edges[:, 1]  # unique_edges returns them sorted by this key
    local = [(0, 1), (1, 2), (2, 0)]
    cols = [faces]
    for i, j in local:
        lo, hi = np.minimum(faces[:, i], faces[:, j]), np.maximum(faces[:, i], faces[:, j])
        cols.append((n + np.searchsorted(key, lo * n + hi))[:, None])
    return P2Mesh(np.concatenate([vertices, nodes.points]), np.concatenate(cols, axis=1), n, nodes)


def _shape_functions() -> tuple[np.ndarray, np.ndarray]:
    """N (Q, 6) and dN/dxi (Q, 6, 2) at the rule's points."""
    return shape_functions(_BARY)


def shape_functions(bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The six quadratic shape functions N (Q, 6) and their derivatives dN/dxi (Q, 6, 2) at the
    barycentric points ``bary`` (Q, 3) of the reference triangle, in the node order of
    :class:`P2Mesh` ([x0, x1, x2, e01, e12, e20]); xi = (L1, L2) with L0 = 1 - L1 - L2. A field
    with node values u (V + E,) is sum_a N_a u[elements[:, a]] inside each element."""
    l0, l1, l2 = np.asarray(bary, dtype=np.float64).T
    val = np.stack([l0 * (2 * l0 - 1), l1 * (2 * l1 - 1), l2 * (2 * l2 - 1), 4 * l0 * l1, 4 * l1 * l2, 4 * l2 * l0], 1)
    d0, d1, d2 = np.array([-1.0, -1.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0])
    grad = np.stack(
        [
            (4 * l0 - 1)[:, None] * d0,
            (4 * l1 - 1)[:, None] * d1,
            (4 * l2 - 1)[:, None] * d2,
            4 * (l1[:, None] * d0 + l0[:, None] * d1),
            4 * (l2[:, None] * d1 + l1[:, None] * d2),
            4 * (l0[:, None] * d2 + l2[:, None] * d0),
        ],
        axis=1,
    )
    return val, grad


def _element_matrices(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Element stiffness and mass (B, 6, 6) each, of the elements whose nodes are x (B, 6, 3)."""
    val, grad = _shape_functions()
    jac = np.einsum("bai,qad->bqid", x, grad)  # (B, Q, 3, 2)
    g = np.einsum("bqid,bqie->bqde", jac, jac)  # (B, Q, 2, 2)
    det = g[..., 0, 0] * g[..., 1, 1] - g[..., 0, 1] * g[..., 1, 0]
    area = np.sqrt(np.maximum(det, 0.0)) * _WEIGHTS  # (B, Q)
    inv = np.stack([np.stack([g[..., 1, 1], -g[..., 0, 1]], -1), np.stack([-g[..., 1, 0], g[..., 0, 0]], -1)], -2)
    inv = inv / np.where(det > 0, det, np.inf)[..., None, None]
    stiff = np.einsum("qad,bqde,qce->bac", grad, inv * area[..., None, None], grad)
    mass = np.einsum("qa,bq,qc->bac", val, area, val)
    return stiff, mass


def p2_matrices(mesh: P2Mesh) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """The stiffness K (positive semi-definite) and the consistent mass M (positive definite),
    (V + E, V + E) CSR each, symmetric."""
    n = mesh.nodes.shape[0]
    rows, cols, kv, mv = [], [], [], []
    for start in range(0, mesh.elements.shape[0], _BLOCK):
        el = mesh.elements[start : start + _BLOCK]
        stiff, mass = _element_matrices(mesh.nodes[el])
        rows.append(np.repeat(el, 6, axis=1).ravel())
        cols.append(np.tile(el, (1, 6)).ravel())
        kv.append(stiff.ravel())
        mv.append(mass.ravel())
    r, c = np.concatenate(rows), np.concatenate(cols)
    k = sp.csr_matrix((np.concatenate(kv), (r, c)), shape=(n, n))
    m = sp.csr_matrix((np.concatenate(mv), (r, c)), shape=(n, n))
    return ((k + k.T) * 0.5).tocsr(), ((m + m.T) * 0.5).tocsr()


def vertex_quadrature(mesh: P2Mesh, mass: sp.csr_matrix) -> np.ndarray:
    """Vertex weights (V,) > 0: the integral over the curved surface of each vertex's hat function.

    The linear hat of vertex i is phi_i + (1/2) sum over its edges e of phi_e in the P2 basis, so its
    integral is (M 1)_i + (1/2) sum_e (M 1)_e: the barycentric lumped mass of the curved surface.
    """
    integral = np.asarray(mass.sum(axis=1)).ravel()
    w = integral[: mesh.n_vertices].copy()
    edges, on_edge = mesh.edges.edges, integral[mesh.n_vertices :]
    np.add.at(w, edges[:, 0], 0.5 * on_edge)
    np.add.at(w, edges[:, 1], 0.5 * on_edge)
    return w
