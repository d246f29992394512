"""Compiled least-squares residuals by Householder QR (serial numba): the referee's correction.

:func:`least_squares_residuals` is the residual y - D argmin |D c - y| of many small fits at
once, with the fitted polynomial subtracted through the design itself before the projection, so
that a residual of ~1e-8 of y (a fine row's height beyond degree 5) keeps its digits; the normal
equations of :mod:`torch_lbo.fit._kernels` would square the condition number there.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["least_squares_residuals"]


@njit(cache=True)
def _householder(at, k, m, vs, beta):  # pragma: no cover - compiled
    """In place: the Householder QR of A (k, m), k >= m, stored transposed (``at`` (m, >= k): column
    c of A is at[c, :k], contiguous): R in at[c, :c+1]; the reflectors I - beta_j v_j v_j^T in
    vs[j, :k] (v_j[j] = 1, zeros before), beta (m,)."""
    for j in range(m):
        norm = 0.0
        for i in range(j, k):
            norm += at[j, i] * at[j, i]
        norm = np.sqrt(norm)
        for i in range(k):
            vs[j, i] = 0.0
        if norm == 0.0:
            beta[j] = 0.0
            continue
        alpha = -norm if at[j, j] >= 0 else norm
        v0 = at[j, j] - alpha
        vs[j, j] = 1.0
        for i in range(j + 1, k):
            vs[j, i] = at[j, i] / v0
        beta[j] = -v0 / alpha
        for c in range(j, m):
            _reflect(vs, beta, at[c], k, j)


@njit(cache=True)
def _reflect(vs, beta, x, k, j):  # pragma: no cover - compiled
    s = 0.0
    for i in range(j, k):
        s += vs[j, i] * x[i]
    s *= beta[j]
    for i in range(j, k):
        x[i] -= s * vs[j, i]


@njit(cache=True)
def _residuals(design, y, counts, out):  # pragma: no cover - compiled
    rows, width, m = design.shape
    at = np.empty((m, width))
    vs = np.empty((m, width))
    beta = np.empty(m)
    x = np.empty(width)
    coef = np.empty(m)
    for r in range(rows):
        # only the row's own slots (a padded slot is a zero row of the design: it changes nothing)
        k = counts[r]
        for i in range(k, width):
            out[r, i] = 0.0
        if k < m:
            for i in range(k):
                out[r, i] = np.nan
            continue
        for i in range(k):
            for c in range(m):
                at[c, i] = design[r, i, c]
        _householder(at, k, m, vs, beta)
        # the coefficients (Q^T y, then R's back substitution), NaN where R is singular
        for i in range(k):
            x[i] = y[r, i]
        for j in range(m):
            _reflect(vs, beta, x, k, j)
        singular = False
        for j in range(m - 1, -1, -1):
            s = x[j]
            for c in range(j + 1, m):
                s -= at[c, j] * coef[c]
            if at[j, j] == 0.0:
                singular = True
                break
            coef[j] = s / at[j, j]
        if singular:
            for i in range(k):
                out[r, i] = np.nan
            continue
        # y minus the fitted polynomial, evaluated with the design itself (small on fine rows) ...
        for i in range(k):
            s = y[r, i]
            for c in range(m):
                s -= design[r, i, c] * coef[c]
            x[i] = s
        # ... and only that remainder projected onto the design's orthogonal complement
        for j in range(m):
            _reflect(vs, beta, x, k, j)
        for j in range(m):
            x[j] = 0.0
        for j in range(m - 1, -1, -1):
            _reflect(vs, beta, x, k, j)
        for i in range(k):
            out[r, i] = x[i]


def least_squares_residuals(design: np.ndarray, y: np.ndarray, counts: np.ndarray | None = None) -> np.ndarray:
    """(P, K) the residual of each row's least-squares fit of ``y`` (P, K) by the columns of
    ``design`` (P, K, M): y - D argmin |D c - y|, by Householder QR, with the fitted polynomial
    subtracted using D itself before the projection (the residual can be ~1e-8 of y on fine rows;
    projecting y directly would leave rounding x cond(D) x |y|). ``counts`` (P,): each row's
    leading slots that hold points (default all K; the others are returned as 0). NaN rows where
    R is exactly singular or a row has fewer points than M."""
    out = np.empty(y.shape)
    counts = np.full(y.shape[0], y.shape[1], dtype=np.int64) if counts is None else np.asarray(counts, np.int64)
    _residuals(np.ascontiguousarray(design, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64), counts, out)
    return out
