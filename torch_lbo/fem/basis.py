"""The high-order eigenbasis of a mesh: P2 eigenpairs, restricted to the vertices.

The pencil K psi = lambda M psi of :mod:`torch_lbo.fem.p2` is solved on vertices + edge nodes;
the eigenvectors are kept at the vertices, where the features live, where they are accurate to
the P2 solution's O(h^3). They must also be orthonormal in the vertex quadrature w that
heat_diffusion, lowpass and the spectral layers use (Psi^T diag(w) f). The hat-function weights
(:func:`vertex_quadrature`) integrate products of high modes poorly on coarse meshes (a 7.5%
Gram error at k = 64 on 642 random-point vertices), and making the vectors orthonormal in them
would move the vectors by that much. So w is fitted: the weights closest to the hat weights
under which the first m restricted eigenvectors have the Gram matrix they have in the P2 inner
product (the identity), a regularised least-squares moment fit (the products of eigenvectors
span the band-limited functions, so w is a quadrature accurate for those). The remaining error is
removed by Gram-Schmidt in ascending eigenvalue order, which leaves the low modes where they
are. Measured (benchmarks/diffusion_spectrum.py): the Gram error falls 5x, and HKS across
meshings of one shape differs 10-25x less than cotan's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .p2 import P2Mesh, p2_matrices, p2_mesh, vertex_quadrature
from .pencil import orthonormalize, smallest_eigenpairs, weyl_estimate

__all__ = ["VertexBasis", "p2_eigenbasis"]

# Work bound of the moment fit, in multiply-adds: the number m of modes whose products it fits is
# lowered until the (P = m(m+1)/2)-sized system costs at most this (m = 64 up to ~1.2k vertices,
# ~37 at 10k, ~18 at 164k, where the hat weights are accurate anyway): ~1 s.
_MOMENT_BUDGET = 5e9
# The moment fit's pull towards the hat weights (relative to its data term), and the smallest
# weight it may give, as a fraction of the hat weight.
_MOMENT_PULL = 1e-2
_MIN_RATIO = 0.2
# How much the moment fit favours the low modes' products (the rate in R, _moment_weights): 2 cut
# the long-time HKS difference across meshings 3x on the benchmark's ellipsoid against none.
_LOW_MODES_FIRST = 2.0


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


def _moment_weights(vectors: np.ndarray, hat: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Vertex weights w near the hat weights under which the first m restricted eigenvectors are
    as orthonormal as they are in the P2 inner product (module docstring).

    Minimises |R (A w - vec(I))|^2 + lam |(w - hat) / hat|^2 over the products of the first m
    vectors (A, P = m(m+1)/2 rows; R weights the product of modes i, j by
    exp(-2 (lambda_i + lambda_j) / lambda_m), so that the low modes, which a coarse mesh resolves
    and every diffusion and descriptor leans on most, are fitted first) with w >= 0.2 hat: in closed form (primal or dual, the smaller) when
    that solution is positive, else by bounded least squares (meshes up to 4,000 vertices) or a
    stronger pull to the hat weights. The total is then set to the P2 area exactly.
    """
    n, k = vectors.shape
    m = k
    while m > 8 and (m * (m + 1) // 2) * n * min(n, m * (m + 1) // 2) > _MOMENT_BUDGET:
        m -= 1
    iu = np.triu_indices(m)
    scale = np.where(iu[0] == iu[1], 1.0, np.sqrt(2.0))  # the Frobenius norm of the Gram error
    top = max(float(values[m - 1]), 1e-300)
    scale = scale * np.exp(-_LOW_MODES_FIRST * (values[iu[0]] + values[iu[1]]) / top)
    a = (vectors[:, iu[0]] * vectors[:, iu[1]]).T * scale[:, None] * hat[None, :]  # (P, V), in x = w / hat
    target = np.eye(m)[iu] * scale
    lam = _MOMENT_PULL * float(np.mean((a**2).sum(axis=0)))
    for _ in range(3):  # a stronger pull to the hat weights after each failure
        if a.shape[0] < n:  # dual: x = 1 + A^T y
            y = np.linalg.solve(a @ a.T + lam * np.eye(a.shape[0]), target - a.sum(axis=1))
            x = 1.0 + a.T @ y
        else:
            x = np.linalg.solve(a.T @ a + lam * np.eye(n), a.T @ target + lam)
        if not np.all(np.isfinite(x)):
            break
        if np.all(x >= _MIN_RATIO):
            return _normalised(hat * x, hat)
        if n <= 4000:
            from scipy.optimize import lsq_linear

            stacked = np.vstack([a, np.sqrt(lam) * np.eye(n)])
            rhs = np.concatenate([target, np.full(n, np.sqrt(lam))])
            res = lsq_linear(stacked, rhs, bounds=(_MIN_RATIO, np.inf), method="bvls")
            if np.all(np.isfinite(res.x)):
                return _normalised(hat * res.x, hat)
        lam *= 10.0
    return hat


def _normalised(w: np.ndarray, hat: np.ndarray) -> np.ndarray:
    # the total exactly the P2 area (the constant mode's moment), which the fit trades against the
    # others by up to ~0.5% on coarse meshes
    return w * (hat.sum() / w.sum())


def _orthonormalize_ascending(vectors: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Gram-Schmidt in the order of the eigenvalues, by a Cholesky factor of the Gram matrix: each
    vector changes only by the ones below it, so the accurate low modes stay accurate and the
    quadrature's error goes to the top of the basis (:func:`orthonormalize` in column order)."""
    try:
        return orthonormalize(vectors, weights)
    except np.linalg.LinAlgError as exc:
        n, k = vectors.shape
        raise np.linalg.LinAlgError(
            f"`k`={k} eigenvectors are linearly dependent at this mesh's {n} vertices: the P2 modes above "
            "what the vertices resolve cannot be told apart there. Use a smaller k (a mesh resolves about "
            "V / 8 modes) or a finer mesh"
        ) from exc


def p2_eigenbasis(
    vertices: np.ndarray, faces: np.ndarray, k: int, *, tol: float = 1e-10, bar=None, cluster_gap: float | None = None
) -> VertexBasis:
    """The k smallest eigenpairs of -Delta by isoparametric P2 elements (module docstring).

    Parameters
    ----------
    vertices : (V, 3) float64, faces : (F, 3) int64, a checked mesh
    k : 1 <= k <= V - 1
    tol : ARPACK's tolerance
    bar : tqdm bar counting the solver's solves, or None
    cluster_gap : None for exactly k pairs, else the basis ends at the first gap of that many mean
        level spacings from k on (:func:`torch_lbo.fem.pencil.smallest_eigenpairs`)
    """
    mesh = p2_mesh(vertices, faces)
    stiffness, mass = p2_matrices(mesh)
    weyl = weyl_estimate(k, mass.sum())
    solution = smallest_eigenpairs(
        stiffness, mass, k, tol=tol, bar=bar, coords=mesh.nodes, lambda_k_estimate=weyl, cluster_gap=cluster_gap
    )
    restricted = solution.vectors[: mesh.n_vertices]
    weights = _moment_weights(restricted, vertex_quadrature(mesh, mass), solution.values)
    at_vertices = _orthonormalize_ascending(restricted, weights)
    values = np.maximum(solution.values, 0.0)  # K is positive semi-definite: negatives are rounding
    return VertexBasis(values, at_vertices, weights, solution.certified, mesh, solution.vectors)
