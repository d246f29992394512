"""Spectral tools: eigenbasis of a symmetrizable operator, HKS/WKS descriptors, spectral filters.

Convention: the eigenpairs are those of -Delta, W psi = -lambda M psi, with 0 <= lambda_0 <=
lambda_1 <= ... and eigenvectors M-orthonormal (psi_i^T M psi_j = delta_ij). The descriptor and
filter functions are plain torch functions that broadcast over leading batch dimensions and are
differentiable in the features.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import torch

from .baselines import CotanLaplacian
from .module import LocalizedLBO

__all__ = ["Eigenbasis", "eigs", "heat_diffusion", "hks", "lowpass", "wks"]

log = logging.getLogger(__name__)


@dataclass
class Eigenbasis:
    """The result of :func:`eigs`.

    Attributes
    ----------
    evals : (k,) float64 tensor, ascending, >= 0 (eigenvalues of -Delta)
    evecs : (V, k) float64 tensor, M-orthonormal columns
    mass : (V,) float64 tensor, the diagonal of M
    raw_evals : (k,) float64 tensor, the operator's own eigenvalues before the heat correction

    Unpacks like scipy's ``eigsh`` (and LaPy's, DiffusionNet's) result: ``evals, evecs = eigs(op, k)``.
    """

    evals: torch.Tensor
    evecs: torch.Tensor
    mass: torch.Tensor
    raw_evals: torch.Tensor

    def __iter__(self):
        return iter((self.evals, self.evecs))

    def __len__(self) -> int:
        return 2

    def __getitem__(self, i):
        return (self.evals, self.evecs)[i]

    def to(self, *args, **kwargs) -> Eigenbasis:
        """A copy with every tensor moved/cast by ``torch.Tensor.to(*args, **kwargs)``."""
        return Eigenbasis(*(getattr(self, n).to(*args, **kwargs) for n in ("evals", "evecs", "mass", "raw_evals")))


def _stiffness_and_mass(operator: Any) -> tuple[sp.csr_matrix, np.ndarray, float | None]:
    """(-W, M, t_eff) of a symmetric LocalizedLBO or a CotanLaplacian; t_eff None for cotan."""

    def to_scipy(m: torch.Tensor) -> sp.csr_matrix:
        m = m.detach().cpu()
        if m.layout == torch.sparse_csr:
            arrays = (m.values().double().numpy(), m.col_indices().numpy(), m.crow_indices().numpy())
            return sp.csr_matrix(arrays, shape=tuple(m.shape))
        m = m.coalesce()
        i = m.indices().numpy()
        return sp.csr_matrix((m.values().double().numpy(), (i[0], i[1])), shape=tuple(m.shape))

    if isinstance(operator, LocalizedLBO):
        if not getattr(operator, "symmetric", False):
            raise TypeError(
                "eigs needs a symmetrizable operator: build it with torch_lbo.diffusion_operator(...) or LocalizedLBO(..., method='eq14-symmetric')"
            )
        mass = operator.M.detach().cpu().double().numpy()
        t_eff = float((mass * operator.t.cpu().numpy()).sum() / mass.sum())
        return -to_scipy(operator.W), mass, t_eff
    if isinstance(operator, CotanLaplacian):
        mass = operator.mass.detach().cpu().double().numpy()
        return -(sp.diags(mass) @ to_scipy(operator.matrix)).tocsr(), mass, None
    raise TypeError(f"`operator` must be a symmetric LocalizedLBO or a CotanLaplacian, got {type(operator).__name__}")


def _m_orthonormalize(vecs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Columns made M-orthonormal to rounding (ARPACK's are only to its tolerance)."""
    gram = vecs.T @ (mass[:, None] * vecs)
    chol = np.linalg.cholesky((gram + gram.T) / 2)
    return np.linalg.solve(chol, vecs.T).T


def _shift_invert(a: sp.csr_matrix, m: sp.csc_matrix, sigma: float, bar) -> Any:
    """(A - sigma M)^-1 as a LinearOperator over one sparse LU, counting solves on ``bar``."""
    from scipy.sparse.linalg import LinearOperator, splu

    lu = splu((a - sigma * m).tocsc())

    def solve(x):
        bar.update(1)
        return lu.solve(np.asarray(x, dtype=np.float64))

    return LinearOperator(a.shape, matvec=solve, dtype=np.float64)


def eigs(
    operator: Any,
    k: int,
    *,
    heat_correction: bool = True,
    tol: float = 1e-10,
    progress: bool | None = None,
) -> Eigenbasis:
    """The k smallest eigenpairs of -Delta from a symmetrizable operator.

    Solves -W psi = lambda M psi by ARPACK in shift-invert mode around a small negative shift
    (so that -W - sigma M is positive definite and factorizes), falling back to LOBPCG, and for
    small meshes to a dense solver, if ARPACK fails.

    Parameters
    ----------
    operator : a symmetric LocalizedLBO (``method="eq14-symmetric"``, :func:`torch_lbo.diffusion_operator`), or CotanLaplacian
    k : int, number of eigenpairs (1 <= k < V)
    heat_correction : bool
        The localized operator is a finite-time difference quotient of the heat semigroup,
        L ~ (e^{t Delta} - I) / t, so its eigenvalues are mu = (1 - e^{-t lambda}) / t rather than
        lambda (an O(t lambda) bias: 4.6% at lambda = 30 on a 10k-vertex unit sphere). With the
        correction, lambda = -ln(1 - t mu) / t with t the mass-weighted mean of t_x, which is
        exact for a uniform t on a flat surface. Ignored for the cotangent Laplacian.
    tol : float, ARPACK tolerance
    progress : bool or None
        A tqdm counter of ARPACK's shift-invert solves (ARPACK gives no total to count towards);
        None shows it for k >= 100.

    Returns
    -------
    Eigenbasis
        ``evals, evecs = eigs(...)`` unpacks it; ``.mass`` and ``.raw_evals`` stay attributes.
    """
    a, mass, t_eff = _stiffness_and_mass(operator)
    n = a.shape[0]
    if not isinstance(k, (int, np.integer)) or not 1 <= k < n:
        raise ValueError(f"`k` must be an integer in [1, {n - 1}], got {k!r}")
    m = sp.diags(mass).tocsc()
    start = time.perf_counter()
    scale = float(np.abs(a.diagonal() / mass).max())
    sigma = -1e-8 * scale
    from scipy.sparse.linalg import eigsh
    from tqdm.auto import tqdm

    try:
        disable = (k < 100) if progress is None else not progress
        # Lanczos can stop before it has every copy of a multiple eigenvalue (the sphere's are
        # (2l+1)-fold): ask for a margin of extra pairs with a wide Krylov space, from a fixed
        # start vector so that the result is reproducible, and keep the first k.
        k_solve = min(n - 1, k + max(10, k // 5))
        ncv = min(n, max(2 * k_solve + 1, 40))
        v0 = np.random.default_rng(0).standard_normal(n)
        with tqdm(desc=f"eigs (k={k})", unit="solve", disable=disable, leave=False) as bar:
            opinv = _shift_invert(a, m, sigma, bar)
            vals, vecs = eigsh(a.tocsc(), k=k_solve, M=m, sigma=sigma, which="LM", tol=tol, OPinv=opinv, ncv=ncv, v0=v0)
    except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:  # ARPACK no convergence, singular factor
        log.warning("eigsh shift-invert failed (%s); falling back", exc)
        if n <= 3000:
            from scipy.linalg import eigh

            vals, vecs = eigh(a.toarray(), np.diag(mass), subset_by_index=[0, k - 1])
        else:
            from scipy.sparse.linalg import lobpcg

            x0 = np.random.default_rng(0).standard_normal((n, k))
            vals, vecs = lobpcg(a, x0, B=m, largest=False, tol=1e-8, maxiter=2000)
    order = np.argsort(vals)[:k]
    vals, vecs = vals[order], vecs[:, order]
    vals = np.maximum(vals, 0.0)  # -W is positive semi-definite: negatives are rounding
    vecs = _m_orthonormalize(vecs, mass)
    raw = vals.copy()
    if heat_correction and t_eff is not None:
        arg = t_eff * vals
        bad = arg >= 0.99
        if bad.any():
            warnings.warn(
                f"{int(bad.sum())} eigenvalue(s) are near the operator's ceiling 1/t: left uncorrected",
                stacklevel=2,
            )
        vals = np.where(bad, vals, -np.log1p(-np.minimum(arg, 0.99)) / t_eff)
    log.info("eigs: %d eigenpairs of a %d-vertex operator in %.2f s", k, n, time.perf_counter() - start)
    return Eigenbasis(torch.from_numpy(vals), torch.from_numpy(vecs), torch.from_numpy(mass), torch.from_numpy(raw))


def hks(evals: torch.Tensor, evecs: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
    """Heat kernel signature HKS(x, t) = sum_i exp(-lambda_i t) psi_i(x)^2 (Sun et al. 2009).

    Parameters
    ----------
    evals : (..., k), evecs : (..., V, k), times : (T,)

    Returns
    -------
    (..., V, T)
    """
    times = torch.as_tensor(times, dtype=evals.dtype, device=evals.device)
    filt = torch.exp(-evals[..., None, :, None] * times)  # (..., 1, k, T)
    return ((evecs**2)[..., None] * filt).sum(-2)


def wks(evals: torch.Tensor, evecs: torch.Tensor, energies: torch.Tensor, sigma: float) -> torch.Tensor:
    """Wave kernel signature (Aubry, Schlickewei & Cremers 2011), zero eigenvalues skipped.

    WKS(x, e) = sum_i psi_i(x)^2 g_i(e) / sum_i g_i(e), g_i(e) = exp(-(e - ln lambda_i)^2 / 2 sigma^2).

    Parameters
    ----------
    evals : (..., k), evecs : (..., V, k), energies : (E,) log-eigenvalue centres, sigma : width

    Returns
    -------
    (..., V, E)
    """
    energies = torch.as_tensor(energies, dtype=evals.dtype, device=evals.device)
    positive = evals > 1e-8 * evals.abs().max().clamp_min(1e-300)
    log_l = torch.log(torch.where(positive, evals, torch.ones_like(evals)))
    g = torch.exp(-((energies - log_l[..., None]) ** 2) / (2 * sigma**2)) * positive[..., None]  # (..., k, E)
    num = ((evecs**2)[..., None] * g[..., None, :, :]).sum(-2)
    return num / g.sum(-2)[..., None, :].clamp_min(1e-300)


def heat_diffusion(
    f: torch.Tensor, evals: torch.Tensor, evecs: torch.Tensor, mass: torch.Tensor, t: Any
) -> torch.Tensor:
    """e^{t Delta} f in the eigenbasis: Psi diag(e^{-lambda t}) Psi^T M f.

    Parameters
    ----------
    f : (..., V, C), evals : (k,), evecs : (V, k), mass : (V,), t : float or (C,) per channel

    Returns
    -------
    (..., V, C), differentiable in f (and in t when it is a tensor that requires grad)
    """
    t = torch.as_tensor(t, dtype=f.dtype, device=f.device)
    coef = evecs.T.to(f) @ (mass.to(f)[:, None] * f)  # (..., k, C)
    coef = coef * torch.exp(-evals.to(f)[:, None] * t)
    return evecs.to(f) @ coef


def lowpass(f: torch.Tensor, evecs: torch.Tensor, mass: torch.Tensor, k: int | None = None) -> torch.Tensor:
    """M-orthogonal projection of f onto the first k eigenvectors, shape of f ((..., V, C))."""
    basis = evecs[:, :k] if k is not None else evecs
    basis = basis.to(f)
    return basis @ (basis.T @ (mass.to(f)[:, None] * f))
