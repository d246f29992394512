"""The high-order eigenbasis of a mesh: P2 eigenpairs, restricted to the vertices.

The pencil K psi = lambda M psi of :mod:`torch_lbo.fem.p2` is solved on vertices + edge nodes;
the eigenvectors are kept at the vertices, where the features live. The vertex quadrature w is
the integral of each vertex's hat function over the curved surface (:func:`vertex_quadrature`),
and the restricted vectors are made w-orthonormal by the symmetric (Loewdin) orthonormalization
Psi (Psi^T W Psi)^-1/2, the w-orthonormal basis nearest to them, which moves them by the
quadrature's O(h^2) and leaves each eigenvalue's subspace in place to that order. So every
spectral function (heat_diffusion, lowpass, hks, wks, the spectral layers) computes
Psi^T diag(w) f with the same w the basis is orthonormal in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .p2 import P2Mesh, p2_matrices, p2_mesh, vertex_quadrature
from .pencil import smallest_eigenpairs

__all__ = ["VertexBasis", "p2_eigenbasis"]


@dataclass
class VertexBasis:
    """``values`` (k,), ``vectors`` (V, k) w-orthonormal, ``weights`` (V,) = w, ``certified``,
    ``mesh`` the P2 mesh solved on, ``full`` (V + E, k) the M-orthonormal P2 eigenvectors."""

    values: np.ndarray
    vectors: np.ndarray
    weights: np.ndarray
    certified: bool
    mesh: P2Mesh
    full: np.ndarray


def _loewdin(vectors: np.ndarray, weights: np.ndarray) -> np.ndarray:
    gram = vectors.T @ (weights[:, None] * vectors)
    s, u = np.linalg.eigh((gram + gram.T) / 2)
    if s.min() <= 1e-12 * s.max():
        raise np.linalg.LinAlgError(
            "the eigenvectors are linearly dependent at the vertices (k too large for the mesh)"
        )
    return vectors @ (u / np.sqrt(s)) @ u.T


def p2_eigenbasis(vertices: np.ndarray, faces: np.ndarray, k: int, *, tol: float = 1e-10, bar=None) -> VertexBasis:
    """The k smallest eigenpairs of -Delta by isoparametric P2 elements (module docstring).

    Parameters
    ----------
    vertices : (V, 3) float64, faces : (F, 3) int64, a checked mesh
    k : 1 <= k <= V - 1
    tol : ARPACK's tolerance
    bar : tqdm bar counting the solver's solves, or None
    """
    mesh = p2_mesh(vertices, faces)
    stiffness, mass = p2_matrices(mesh)
    weyl = 4.0 * np.pi * k / float(mass.sum())  # Weyl's law: N(lambda) ~ area * lambda / (4 pi)
    solution = smallest_eigenpairs(stiffness, mass, k, tol=tol, bar=bar, coords=mesh.nodes, lambda_k_estimate=weyl)
    weights = vertex_quadrature(mesh, mass)
    at_vertices = _loewdin(solution.vectors[: mesh.n_vertices], weights)
    values = np.maximum(solution.values, 0.0)  # K is positive semi-definite: negatives are rounding
    return VertexBasis(values, at_vertices, weights, solution.certified, mesh, solution.vectors)
