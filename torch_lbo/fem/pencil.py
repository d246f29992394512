"""The k smallest eigenpairs of a sparse symmetric pencil A x = lambda B x, certified.

A is symmetric positive semi-definite, B symmetric positive definite (diagonal or not). Lanczos
in shift-invert mode can skip a member of a multiple eigenvalue (the sphere's are (2l+1)-fold),
so every answer is checked by Sylvester's law of inertia: the number of eigenvalues below a
shift tau equals the number of negative pivots of an LDL^T factorization of A - tau B. The
result is returned only when that count equals the number of eigenvalues found below tau;
otherwise more pairs are asked for, and in the end a dense solve (small pencils) or a warning.
"""

from __future__ import annotations

import importlib.util
import logging
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = [
    "PencilSolution",
    "completion_limit",
    "count_below",
    "gap_cut",
    "weyl_estimate",
    "nested_dissection",
    "orthonormalize",
    "smallest_eigenpairs",
]

log = logging.getLogger(__name__)

_HAVE_QDLDL = importlib.util.find_spec("qdldl") is not None
# Pencils up to this size are solved densely (exact, and faster than Lanczos with its checks).
_DENSE_MAX = 400
# Eigenvalues closer than this (relative to the largest of the k) are one cluster: the
# certificate's shift goes above the whole cluster that the k-th eigenvalue belongs to.
_CLUSTER_RTOL = 1e-7
# Vectors per step of the block Lanczos (:mod:`torch_lbo.fem.lanczos`): 6 covers the
# multiplicities that symmetric meshes keep exactly (icosahedral irreducibles have at most 5).
_BLOCK = 6
# The block Lanczos's shift, as a fraction of the Weyl estimate of lambda_k: the top of the window
# is where the spectrum is dense and converges last, so the shift sits above the middle (0.5:
# 464 solves on a 2,562-vertex jittered sphere's P2 pencil at k = 160, 0.7: 366).
_SHIFT_FRACTION = 0.7


@dataclass
class PencilSolution:
    """Eigenvalues (k,) ascending, eigenvectors (n, k) B-orthonormal, and how they were certified.

    ``certified`` is True when the inertia count at ``shift`` equals the eigenvalues found below
    it (or the solve was dense); ``solver`` names what ran ("dense", "lanczos").
    """

    values: np.ndarray
    vectors: np.ndarray
    certified: bool
    shift: float
    solver: str


def nested_dissection(adjacency: sp.spmatrix, coords: np.ndarray, leaf: int = 64) -> np.ndarray:
    """A fill-reducing ordering (n,) of a mesh-like sparse matrix by geometric nested dissection.

    The nodes are split at the median of their widest coordinate; the nodes of the lower half
    with a neighbour in the upper half form the separator, ordered last, and both halves are
    ordered the same way first. On surface meshes this gives a factor as sparse as minimum
    degree orderings at a fraction of their time (SuperLU's MMD takes 6 s on a 41k-node P2
    matrix, this 0.15 s, and the factor solves 5x faster than COLAMD's, docs/spectral.md).
    """
    adj = sp.csr_matrix(adjacency)
    out: list[np.ndarray] = []
    todo = [np.arange(adj.shape[0])]  # a stack of pieces; each pushes (sep, upper, lower), so
    while todo:  # lower is ordered first, then upper, then the separator
        idx = todo.pop()
        if isinstance(idx, tuple):  # a separator, placed once both halves are done
            out.append(idx[0])
            continue
        if idx.size <= leaf:
            out.append(idx)
            continue
        c = coords[idx]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        lower = c[:, axis] <= np.median(c[:, axis])
        if lower.all() or not lower.any():
            out.append(idx)
            continue
        lo, hi = idx[lower], idx[~lower]
        touches = np.diff(adj[lo][:, hi].indptr) > 0
        todo.extend([(lo[touches],), hi, lo[~touches]])
    return np.concatenate(out)


def _factor(matrix: sp.spmatrix, perm: np.ndarray | None):
    """A sparse LU of ``matrix`` with diagonal pivoting in the order ``perm`` (SuperLU's minimum
    degree when None), and whether it is an LDL^T (no pivot left the diagonal)."""
    from scipy.sparse.linalg import splu

    if perm is None:
        lu = splu(
            sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )
        return lu, np.array_equal(lu.perm_r, lu.perm_c)
    m = sp.csr_matrix(matrix)[perm][:, perm].tocsc()
    lu = splu(m, permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    return lu, np.array_equal(lu.perm_r, lu.perm_c)


class _Factorization:
    """A symmetric factorization A = P L D L^T P^T without pivoting (which is what Sylvester's
    count needs), with ``solve(x)`` and ``pivots()`` (the diagonal D, None when unknown).

    QDLDL (the OSQP team's LDL^T with an AMD ordering, the ``qdldl`` package) when it is
    installed: it stores only L and solves 2x faster than SuperLU's LU of the same matrix
    (docs/spectral.md); otherwise SuperLU with diagonal pivoting in the order ``perm``.
    """

    def __init__(self, matrix: sp.spmatrix, perm: np.ndarray | None):
        self._qdldl = None
        try:
            import qdldl
        except ImportError:
            qdldl = None
        if qdldl is not None:
            try:
                self._qdldl = qdldl.Solver(sp.csc_matrix(matrix))
            except (ValueError, RuntimeError):  # a zero pivot: SuperLU below says what it can
                self._qdldl = None
        if self._qdldl is None:
            self._lu, self._symmetric = _factor(matrix, perm)
            self._perm = perm
            if perm is not None:
                self._inverse = np.empty_like(perm)
                self._inverse[perm] = np.arange(perm.size)

    def solve(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if self._qdldl is not None:
            return self._qdldl.solve(x)
        if self._perm is None:
            return self._lu.solve(x)
        return self._lu.solve(x[self._perm])[self._inverse]

    def pivots(self) -> np.ndarray | None:
        if self._qdldl is not None:
            return np.asarray(self._qdldl.factors()[1])
        return self._lu.U.diagonal() if self._symmetric else None


def count_below(a: sp.spmatrix, b: sp.spmatrix, tau: float, perm: np.ndarray | None = None) -> int | None:
    """The number of eigenvalues of A x = lambda B x below ``tau`` (Sylvester's inertia).

    From the negative pivots of an LDL^T factorization of A - tau B without pivoting
    (:class:`_Factorization`; ``perm`` the SuperLU fallback's order, e.g. :func:`nested_dissection`);
    None when the factorization met a zero pivot or, in SuperLU, had to pivot off the diagonal
    (the count is then unknown: move tau).
    """
    try:
        d = _Factorization(a - tau * b, perm).pivots()
    except RuntimeError:  # exactly singular
        return None
    if d is None or not np.all(np.isfinite(d)) or np.any(d == 0):
        return None
    return int((d < 0).sum())


#: the largest entry of |Psi^T B Psi - I| that :func:`orthonormalize` accepts (measured: 1e-15-1e-14
#: on every mesh of the tests; a nearly dependent set gives O(1))
_ORTHONORMAL_TOL = 1e-8


def orthonormalize(vecs: np.ndarray, b: sp.spmatrix | np.ndarray) -> np.ndarray:
    """Columns made B-orthonormal to rounding (ARPACK's are only to its tolerance): Gram-Schmidt in
    column order, by a Cholesky factor of the Gram matrix, so each column changes only by the ones
    before it. ``b`` is a sparse matrix or the (n,) diagonal of one."""

    def apply_b(x):
        return b[:, None] * x if isinstance(b, np.ndarray) and b.ndim == 1 else b @ x

    gram = vecs.T @ apply_b(vecs)
    chol = np.linalg.cholesky((gram + gram.T) / 2)
    out = np.linalg.solve(chol, vecs.T).T
    # a Gram matrix that is singular to rounding can still factor (a nearly dependent set, e.g.
    # more high-order modes than a coarse mesh's vertices carry): its "orthonormal" columns then
    # are not, so the result is checked rather than returned silently wrong
    error = np.abs(out.T @ apply_b(out) - np.eye(out.shape[1])).max() if out.size else 0.0
    if not error <= _ORTHONORMAL_TOL:
        raise np.linalg.LinAlgError(
            f"the {vecs.shape[1]} vectors are linearly dependent to rounding (Gram error {error:.1e} after "
            "orthonormalization)"
        )
    return out


def _dense(a, b, k) -> PencilSolution:
    from scipy.linalg import eigh

    vals, vecs = eigh(a.toarray(), b.toarray(), subset_by_index=[0, k - 1])
    return PencilSolution(vals, vecs, True, float("nan"), "dense")


def _cut(vals: np.ndarray, k: int) -> int | None:
    """The end j >= k of the cluster holding the k-th value: vals[:j] is closed under clusters;
    None when the returned values do not reach past the cluster."""
    top = vals[k - 1]
    tol = _CLUSTER_RTOL * max(abs(top), abs(vals[-1]), 1e-300)
    for j in range(k, vals.size):
        if vals[j] - top > tol:
            return j
    return None


def gap_cut(values: np.ndarray, k: int, gap: float, k_max: int | None = None) -> int | None:
    """The first c in [k, k_max] with values[c] - values[c - 1] >= gap * values[c] / c: a cut after
    c modes at a gap of ``gap`` mean level spacings (Weyl's law: lambda_c / c), never inside a
    near-degenerate cluster; None when ``values`` (ascending) shows none."""
    lam = np.asarray(values, dtype=np.float64)
    top = lam.size - 1 if k_max is None else min(k_max, lam.size - 1)
    for c in range(k, top + 1):
        if lam[c] - lam[c - 1] >= gap * max(lam[c], 1e-300) / c:
            return c
    return None


def weyl_estimate(k: int, area: float) -> float:
    """Weyl's law for a closed surface, N(lambda) ~ area * lambda / (4 pi): lambda_k ~ 4 pi k / area."""
    return 4.0 * np.pi * k / float(area)


def completion_limit(k: int, n: int | None = None) -> int:
    """The most pairs a ``cluster_gap`` solve returns for k asked (of an n-unknown pencil)."""
    limit = k + max(8, k // 4)
    return limit if n is None else min(n - 1, limit)


def _window(k: int, cluster_gap: float | None, k_max: int):
    """The end of the wanted window from the values found so far (ascending): past the k-th
    value's cluster, or, with ``cluster_gap``, at the first such gap from k on (k_max's cluster
    when none comes first); None while the values do not reach past it."""

    def end(values):
        if values.size <= k:
            return None
        j = None if cluster_gap is None else gap_cut(values, k, cluster_gap, k_max)
        if j is None:
            last = k if cluster_gap is None else k_max
            j = _cut(values, last) if values.size > last else None
        return None if j is None else 0.5 * (values[j - 1] + values[j])

    return end


def _trim(values: np.ndarray, k: int, cluster_gap: float | None, k_max: int) -> int:
    """How many of ``values`` (the k_max smallest, certified) the window of :func:`_window` keeps."""
    if cluster_gap is None:
        return k
    j = gap_cut(values, k, cluster_gap, k_max)
    return min(values.size, k_max) if j is None else j


def _block_lanczos(a, b, k, state, solve, tol, perm, window_end, k_max) -> PencilSolution | None:
    """The eigenpairs up to ``window_end`` (:func:`_window`) by :func:`shift_invert_lanczos` around
    the shift in ``state``, certified by inertia, or None (not converged within 4 k_max + 80
    vectors, or the count differs)."""
    from .lanczos import shift_invert_lanczos

    n = a.shape[0]

    def solve_block(x):
        return np.column_stack([solve(x[:, i]) for i in range(x.shape[1])])

    found = shift_invert_lanczos(
        solve_block,
        b,
        state["sigma"],
        window_end,
        block=_BLOCK,
        tol=tol,
        max_dim=min(n - _BLOCK, 4 * k_max + 80),
        first_check=2 * k,
    )
    if not found.done or found.values.size < k:
        log.info("eigs: block Lanczos did not converge in %d solves; ARPACK next", found.solves)
        return None
    j, tau = found.values.size, float(found.end)
    count = count_below(a, b, tau, perm)
    if count != j:
        log.info("eigs: %s eigenvalues below %.6g, block Lanczos found %d; ARPACK next", count, tau, j)
        return None
    # the Ritz vectors of a fully reorthogonalized basis are B-orthonormal to rounding already
    keep = min(j, k_max)  # as _trimmed keeps on the ARPACK path
    return PencilSolution(found.values[:keep], found.vectors[:, :keep], True, float(tau), "block-lanczos")


def smallest_eigenpairs(
    a: sp.spmatrix,
    b: sp.spmatrix,
    k: int,
    *,
    tol: float = 1e-10,
    bar=None,
    max_tries: int = 4,
    dense_max: int = _DENSE_MAX,
    coords: np.ndarray | None = None,
    lambda_k_estimate: float | None = None,
    cluster_gap: float | None = None,
) -> PencilSolution:
    """The k smallest eigenpairs of A x = lambda B x, certified by inertia.

    Parameters
    ----------
    a : (n, n) sparse, symmetric positive semi-definite
    b : (n, n) sparse, symmetric positive definite
    k : int, 1 <= k < n
    tol : ARPACK's relative tolerance
    bar : a tqdm bar counting shift-invert solves, or None
    max_tries : Lanczos runs, each asking for more pairs than the last, before the fallback
    dense_max : pencils up to this size are solved densely
    coords : (n, 3) positions of the unknowns, for a nested-dissection ordering of the factors
        (much faster than SuperLU's own orderings on meshes); None uses those
    lambda_k_estimate : a guess of the k-th eigenvalue (e.g. Weyl's law, 4 pi k / area), for a
        shift inside the window and the block Lanczos when k >= 50
    cluster_gap : float or None
        None returns exactly k pairs. A number returns the first c >= k pairs that end at a gap of
        at least that many mean level spacings (:func:`gap_cut`), c <= k + max(8, k // 4) (that
        many when no gap comes first): a basis that never cuts a near-degenerate cluster

    Returns
    -------
    PencilSolution
    """
    n = a.shape[0]
    k_max = k if cluster_gap is None else completion_limit(k, n)
    if n <= dense_max:
        return _trimmed(_dense(a, b, k_max), k, cluster_gap, k_max)
    a = sp.csc_matrix(a)
    b = sp.csc_matrix(b)
    scale = float(np.abs(a.diagonal() / b.diagonal()).max())
    # SuperLU's own orderings are slow on meshes: the fallback factors in a nested-dissection order
    perm = None if coords is None or _HAVE_QDLDL else nested_dissection(a + b, np.asarray(coords, dtype=np.float64))
    # The shift: just below 0 (A - sigma B positive definite) for ARPACK, or, given an estimate
    # of lambda_k for a large k, inside the window [0, lambda_k] for the block Lanczos (an
    # indefinite factor, in the LDL^T order), which needs half ARPACK's time there. Whatever it
    # misses, the certificate says so, and ARPACK from below 0 follows.
    mid = lambda_k_estimate is not None and k >= 50 and np.isfinite(lambda_k_estimate)
    state = {}

    def factor(sigma):
        state["factor"] = _Factorization(a - sigma * b, perm)
        state["sigma"] = sigma

    factor(_SHIFT_FRACTION * float(lambda_k_estimate) if mid else -1e-8 * scale)

    def solve(x):
        if bar is not None:
            bar.update(1)
        return state["factor"].solve(x)

    if mid:  # the block Lanczos first; ARPACK (below 0) if its answer cannot be certified
        found = _block_lanczos(a, b, k, state, solve, tol, perm, _window(k, cluster_gap, k_max), k_max)
        if found is not None:
            return found
        factor(-1e-8 * scale)
    return _trimmed(_arpack(a, b, k_max, state, factor, solve, tol, perm, max_tries, scale), k, cluster_gap, k_max)


def _trimmed(solution: PencilSolution, k: int, cluster_gap: float | None, k_max: int) -> PencilSolution:
    keep = _trim(solution.values, k, cluster_gap, k_max)
    return PencilSolution(
        solution.values[:keep], solution.vectors[:, :keep], solution.certified, solution.shift, solution.solver
    )


def _arpack(a, b, k, state, factor, solve, tol, perm, max_tries, scale) -> PencilSolution:
    """The k smallest eigenpairs by ARPACK in shift-invert mode (scipy ``eigsh``) at the shift in
    ``state``, more pairs asked for until the inertia count at a shift above them agrees."""
    from scipy.sparse.linalg import LinearOperator, eigsh

    n = a.shape[0]
    opinv = LinearOperator(a.shape, matvec=solve, dtype=np.float64)
    extra = max(10, k // 10)
    rng = np.random.default_rng(0)
    vals = vecs = None
    for attempt in range(max_tries):
        k_solve = min(n - 1, k + extra)
        # 1.5 k Lanczos vectors: ARPACK's default 2k costs more in orthogonalization than it saves
        ncv = min(n, max(k_solve + k_solve // 2, k_solve + 20, 40))
        try:
            vals, vecs = eigsh(
                a,
                k=k_solve,
                M=b,
                sigma=state["sigma"],
                which="LM",
                tol=tol,
                OPinv=opinv,
                ncv=ncv,
                v0=rng.standard_normal(n),
            )
        except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:  # ARPACK did not converge
            log.warning("eigsh shift-invert failed (%s), attempt %d", exc, attempt + 1)
            extra *= 2
            continue
        order = np.argsort(vals)
        vals, vecs = vals[order], vecs[:, order]
        j = _cut(vals, k)
        if j is None:  # the k-th cluster reaches the last value returned: ask for more
            if k_solve == n - 1:
                break
            extra *= 2
            continue
        tau = 0.5 * (vals[j - 1] + vals[j])
        count = count_below(a, b, tau, perm)
        if count is None:  # a pivot off the diagonal: try a nearby shift
            tau = vals[j - 1] + 0.25 * (vals[j] - vals[j - 1])
            count = count_below(a, b, tau, perm)
        if count == j:
            vecs = orthonormalize(vecs[:, :k], b)
            return PencilSolution(vals[:k], vecs, True, float(tau), "lanczos")
        log.info("eigs: %s eigenvalues below %.6g, %d found: asking for more", count, tau, j)
        if state["sigma"] > 0:  # the window around a middle shift missed some: shift below 0
            factor(-1e-8 * scale)
            continue
        extra = extra * 2 + (0 if count is None else max(count - j, 0))
    if n <= 5000:
        return _dense(a, b, k)
    if vals is None:
        raise RuntimeError(f"eigs: ARPACK failed on this {n}-unknown pencil in {max_tries} tries")
    warnings.warn(
        f"eigs: the {k} smallest eigenpairs of this {n}-unknown pencil could not be certified "
        f"(Lanczos missed eigenvalues after {max_tries} tries); the result may skip some",
        RuntimeWarning,
        stacklevel=4,
    )
    vecs = orthonormalize(vecs[:, :k], b)
    return PencilSolution(vals[:k], vecs, False, float("nan"), "lanczos")
