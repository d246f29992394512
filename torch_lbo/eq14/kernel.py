"""The kernel of eq. (14) of Li, Xu & Zhang (2015), written once for the whole library.

For a row vertex x with kernel time t_x and a vertex p of its ball at distance d = d(p, x),

    G_t(d) = exp(-d^2 / (4 t)) / (4 pi t^2),                 (the heat kernel of eq. (14))
    w_xp  = G_{t_x}(d) * A(p) / 3     (p != x),     w_xx = -sum_{p != x} w_xp,

so that (L f)(x) = sum_p w_xp f(p) = sum_p w_xp (f(p) - f(x)) approximates Delta = div grad
(negative semi-definite; Delta x = 2 H). A(p) / 3 is the lumped (barycentric) mass of p. The
symmetric variant, the mesh and PCD Laplacians and the Section 5 fitting all use
:func:`heat_kernel`; every assembly closes its rows with :func:`close_rows`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["close_rows", "heat_kernel"]


def heat_kernel(d: np.ndarray, t: np.ndarray | float, weight: np.ndarray | float = 1.0) -> np.ndarray:
    """weight * G_t(d) = weight * exp(-d^2 / (4 t)) / (4 pi t^2), broadcast (float64).

    Parameters
    ----------
    d : array of distances (mesh units)
    t : kernel time(s), mesh units squared, broadcastable against ``d``
    weight : quadrature weight(s) (the lumped mass A(p)/3 in eq. (14)), broadcastable
    """
    return weight * np.exp(-(d**2) / (4.0 * t)) / (4.0 * math.pi * t**2)


def close_rows(w: np.ndarray, local_row: np.ndarray, is_diagonal: np.ndarray, n_rows: int) -> np.ndarray:
    """Set each row's diagonal entry to minus the sum of its off-diagonal entries, in place.

    Parameters
    ----------
    w : (nnz,) float64, the entries of ``n_rows`` consecutive CSR rows (the diagonal's value ignored)
    local_row : (nnz,) int64, each entry's row, 0..n_rows-1
    is_diagonal : (nnz,) bool, the entries on the diagonal (one per row)
    n_rows : int

    Returns
    -------
    ``w``, whose rows now sum to zero (constants are in the kernel)
    """
    w[is_diagonal] = 0.0
    w[is_diagonal] = -np.bincount(local_row, weights=w, minlength=n_rows)[local_row[is_diagonal]]
    return w
