"""Block shift-invert Lanczos for the pencils of :mod:`torch_lbo.fem.pencil`, in BLAS-3.

The operator is T = (A - sigma B)^-1 B, self-adjoint in the B inner product, with eigenvalues
theta = 1 / (lambda - sigma): the pencil's eigenvalues nearest the shift are T's largest in
magnitude, on both sides of it. A block of ``block`` vectors is extended by T at each step and
B-orthogonalized against the whole basis twice (full reorthogonalization, as matrix products),
and the Ritz pairs of the projected matrix are checked from time to time. Against ARPACK's
implicitly restarted single-vector Lanczos (scipy ``eigsh``) this keeps every solve's
information (no restart), does its orthogonalization in matrix-matrix products instead of
ARPACK's matrix-vector ones (70% of eigsh's time on a 10k-unknown P2 pencil with k = 176): half
eigsh's time there (docs/spectral.md). (Solving a block's columns in parallel threads was slower
on 2 cores: the solver threads and BLAS's compete.) It stops when every
Ritz value below the end of the wanted window has converged; the caller then certifies the count
by inertia (:func:`torch_lbo.fem.pencil.count_below`), as for ARPACK's answers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = ["LanczosResult", "shift_invert_lanczos"]

# Directions of a new block whose B-norm falls below this fraction of the block's norm before
# orthogonalization are deflated (the Krylov space is invariant there) and replaced by random ones.
_DEFLATION = 1e-10


@dataclass
class LanczosResult:
    """Converged Ritz pairs ``values`` (j,) ascending, ``vectors`` (n, j) B-orthonormal (to
    rounding), all below ``end`` (the window's end, nan when never reached), the number of
    ``solves``, and ``done``: every Ritz value below ``end`` converged (otherwise the basis
    reached ``max_dim`` first)."""

    values: np.ndarray
    vectors: np.ndarray
    end: float
    solves: int
    done: bool


class _Rows:
    """The Lanczos basis as rows, stored in chunks of ``chunk`` rows (a multiple of the block, so
    a block never straddles two chunks). Growing it allocates one chunk and copies nothing: a
    contiguous array grown 1.5x at a time held the old and the new copy at once (2.5x the basis,
    1.5 GiB more at 655k unknowns and k = 128). Products run chunk by chunk, still BLAS-3."""

    def __init__(self, n: int, chunk: int) -> None:
        self.n, self.chunk, self.parts, self.size = n, chunk, [], 0

    def append(self, x: np.ndarray) -> None:
        """Append the columns of x (n, s) as rows."""
        part, at = divmod(self.size, self.chunk)
        if part == len(self.parts):
            self.parts.append(np.empty((self.chunk, self.n)))
        self.parts[part][at : at + x.shape[1]] = x.T
        self.size += x.shape[1]

    def _spans(self, lo: int, hi: int):
        for p, part in enumerate(self.parts):
            a, b = max(lo, p * self.chunk), min(hi, (p + 1) * self.chunk)
            if a < b:
                yield part[a - p * self.chunk : b - p * self.chunk], a - lo, b - lo

    def dot(self, v: np.ndarray, lo: int, hi: int) -> np.ndarray:
        """Q[lo:hi] @ v, (hi - lo, s)."""
        out = np.empty((hi - lo, v.shape[1]))
        for rows, a, b in self._spans(lo, hi):
            out[a:b] = rows @ v
        return out

    def combine(self, c: np.ndarray, lo: int, hi: int) -> np.ndarray:
        """Q[lo:hi].T @ c, (n, s)."""
        out = np.zeros((self.n, c.shape[1]))
        for rows, a, b in self._spans(lo, hi):
            out += rows.T @ c[a:b]
        return out

    def stack(self, hi: int) -> np.ndarray:
        """Q[:hi] as one (hi, n) array (a copy; only for the rare deflation)."""
        return np.vstack([rows for rows, _, _ in self._spans(0, hi)]) if hi else np.zeros((0, self.n))


def _orthonormal_block(w, bw, qt, m, floor, rng, b):
    """A B-orthonormal x (n, s) and r (s, s) with w = x r, and b @ x; ``bw`` = b @ w. Two
    sweeps of Cholesky QR through the eigen-decomposition of the Gram matrix (b @ x follows from
    b @ w without another product). Directions of B-norm below ``floor`` are deflated: random
    vectors orthogonal to the basis rows qt[:m] (a :class:`_Rows`) replace them, with rows of zero
    in r."""
    s = w.shape[1]
    r_total = np.eye(s)
    x, bx = w, bw
    for sweep in range(2):
        gram = x.T @ bx
        ev, u = np.linalg.eigh((gram + gram.T) * 0.5)
        keep = ev > (floor**2 if sweep == 0 else 1e-24 * max(float(ev[-1]), 1e-300))
        root = np.sqrt(np.where(keep, ev, 1.0))
        x, bx = (x @ u) / root, (bx @ u) / root
        r = (u * root).T
        if not keep.all():
            lost = np.flatnonzero(~keep)
            basis = np.vstack([qt.stack(m), x[:, keep].T])  # (p, n), B-orthonormal rows
            bbasis = (b @ basis.T).T
            fresh = rng.standard_normal((x.shape[0], lost.size))
            for _ in range(2):
                fresh -= basis.T @ (bbasis @ fresh)
            bfresh = b @ fresh
            g = fresh.T @ bfresh
            inv = np.linalg.inv(np.linalg.cholesky((g + g.T) * 0.5)).T
            x[:, lost], bx[:, lost] = fresh @ inv, bfresh @ inv
            r[lost] = 0.0
        r_total = r @ r_total
    return x, r_total, bx


def shift_invert_lanczos(
    solve_block: Callable[[np.ndarray], np.ndarray],
    b: sp.spmatrix,
    sigma: float,
    window_end: Callable[[np.ndarray], float | None],
    *,
    block: int = 8,
    tol: float = 1e-10,
    max_dim: int,
    first_check: int,
    seed: int = 0,
) -> LanczosResult:
    """Eigenpairs of A x = lambda B x nearest ``sigma`` until a window of them has converged.

    Parameters
    ----------
    solve_block : (n, s) -> (n, s), x -> (A - sigma B)^-1 x
    b : (n, n) sparse, symmetric positive definite
    sigma : the shift
    window_end : from the converged eigenvalues (ascending) the end of the wanted window (every
        eigenvalue below it is wanted), or None while they do not yet reach past it
    block : vectors per step
    tol : relative residual of theta = 1 / (lambda - sigma) at which a Ritz pair has converged
        (ARPACK's measure)
    max_dim : the largest basis
    first_check : the basis size of the first convergence check (then every two blocks)
    seed : of the random start block

    Returns
    -------
    LanczosResult with the converged pairs below the window's end (all of them when ``done``)
    """
    n = b.shape[0]
    max_dim = min(max_dim, n - block)
    rng = np.random.default_rng(seed)
    # the basis as rows in chunks, grown as needed: a basis of max_dim would be 6 GB at 655k
    # unknowns and k = 128, where ~370 vectors (1.9 GB) converge. B times the basis is not stored:
    # Q^T B w = Q^T (B w), one more sparse product per step.
    qt = _Rows(n, 16 * block)
    h = np.zeros((max_dim + 2 * block, max_dim + block))
    start = rng.standard_normal((n, block))
    x, _, bx = _orthonormal_block(start, b @ start, qt, 0, 0.0, rng, b)
    m, solves, check = 0, 0, max(first_check, block)
    values = vectors = ok = None
    end = None
    while m + block <= max_dim:
        qt.append(x)
        w = solve_block(bx)
        solves += block
        scale = float(np.linalg.norm(w, axis=0).max())
        top = m + block
        # the three-term recurrence (the last two blocks), then one full reorthogonalization
        lo = max(0, m - block)
        coef = np.zeros((top, block))
        coef[lo:] = qt.dot(b @ w, lo, top)
        w -= qt.combine(coef[lo:], lo, top)
        again = qt.dot(b @ w, 0, top)
        w -= qt.combine(again, 0, top)
        coef += again
        h[:top, m:top] = coef
        bw = b @ w
        # a direction whose Euclidean norm fell below _DEFLATION of the step's is deflated; the
        # B-norm floor follows through the ratio of the two norms of the new block
        ratio = np.sqrt(max(float(np.einsum("ij,ij->", w, bw)), 1e-300)) / max(float(np.linalg.norm(w)), 1e-300)
        x, r, bx = _orthonormal_block(w, bw, qt, top, _DEFLATION * scale * ratio, rng, b)
        h[top : top + block, m:top] = r
        m = top
        if m < check and m + block <= max_dim:
            continue
        check = m + max(4 * block, m // 8)
        proj = h[:m, :m]
        theta, y = np.linalg.eigh((proj + proj.T) * 0.5)
        residual = np.linalg.norm(r @ y[m - block : m], axis=0)
        ok = residual <= tol * np.abs(theta)
        with np.errstate(divide="ignore"):
            lam = sigma + 1.0 / theta
        end = window_end(np.sort(lam[ok]))
        if end is None:
            continue
        values, vectors = lam, y
        inside = lam < end
        if np.all(ok[inside]):
            pick = np.flatnonzero(inside)[np.argsort(lam[inside])]
            return LanczosResult(lam[pick], qt.combine(y[:, pick], 0, m), float(end), solves, True)
    if values is None or end is None:
        return LanczosResult(np.zeros(0), np.zeros((n, 0)), float("nan"), solves, False)
    inside = np.flatnonzero(ok & (values < end))
    inside = inside[np.argsort(values[inside])]
    return LanczosResult(values[inside], qt.combine(vectors[:, inside], 0, vectors.shape[0]), float(end), solves, False)
