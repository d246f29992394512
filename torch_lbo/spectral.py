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
from .storage.operator import SparseOperator

__all__ = ["Eigenbasis", "eigs", "heat_diffusion", "hks", "lowpass", "wks"]

log = logging.getLogger(__name__)


@dataclass
class Eigenbasis:
    """The result of :func:`eigs`.

    Attributes
    ----------
    evals : (k,) float64 tensor, ascending, >= 0 (eigenvalues of -Delta)
    evecs : (V, k) float64 tensor, M-orthonormal columns (psi_i^T diag(mass) psi_j = delta_ij)
    mass : (V,) float64 tensor, the diagonal of M, the vertex quadrature every spectral function uses
    raw_evals : (k,) float64 tensor, the pencil's own eigenvalues (before eq. (14)'s heat correction)
    certified : the k values are the k smallest of the pencil (Sylvester's inertia at a shift above
        them, or a dense solve); False only after a warning
    element : what was solved: ``"p2"`` (the mesh's high-order basis) or ``"operator"`` (an
        operator's own pencil)

    Unpacks like scipy's ``eigsh`` (and LaPy's, DiffusionNet's) result: ``evals, evecs = eigs(...)``.
    """

    #: The tensor fields, in constructor order (what ``to`` moves and the cache stores).
    TENSORS = ("evals", "evecs", "mass", "raw_evals")

    evals: torch.Tensor
    evecs: torch.Tensor
    mass: torch.Tensor
    raw_evals: torch.Tensor
    certified: bool = True
    element: str = "operator"

    def __repr__(self) -> str:
        k, n = self.evals.numel(), self.evecs.shape[0]
        span = f"{float(self.evals[0]):.4g} .. {float(self.evals[-1]):.4g}" if k else "empty"
        return (
            f"Eigenbasis(k={k}, vertices={n}, evals {span}, element={self.element!r}, "
            f"certified={self.certified}, dtype={self.evecs.dtype})"
        )

    def __iter__(self):
        return iter((self.evals, self.evecs))

    def __len__(self) -> int:
        return 2

    def __getitem__(self, i):
        return (self.evals, self.evecs)[i]

    def to(self, *args, **kwargs) -> Eigenbasis:
        """A copy with every tensor moved/cast by ``torch.Tensor.to(*args, **kwargs)``."""
        moved = (getattr(self, n).to(*args, **kwargs) for n in self.TENSORS)
        return Eigenbasis(*moved, certified=self.certified, element=self.element)


def _to_scipy(m: torch.Tensor) -> sp.csr_matrix:
    m = m.detach().cpu()
    if m.layout == torch.sparse_csr:
        arrays = (m.values().double().numpy(), m.col_indices().numpy(), m.crow_indices().numpy())
        return sp.csr_matrix(arrays, shape=tuple(m.shape))
    m = m.coalesce()
    i = m.indices().numpy()
    return sp.csr_matrix((m.values().double().numpy(), (i[0], i[1])), shape=tuple(m.shape))


def _stiffness_and_mass(operator: Any) -> tuple[sp.csr_matrix, np.ndarray, float | None]:
    """(-W, M, t_eff) of a symmetric LocalizedLBO or a CotanLaplacian; t_eff None without a kernel time."""
    if isinstance(operator, LocalizedLBO):
        if not getattr(operator, "symmetric", False):
            raise TypeError(
                f"eigs needs a symmetric operator (this is method={operator.method!r}): pass the mesh, "
                "eigs(vertices, faces, k=k), for the high-order basis, or torch_lbo.diffusion_operator(...)"
            )
        mass = operator.M.detach().cpu().double().numpy()
        t_eff = None
        if operator.t is not None:
            t_eff = float((mass * operator.t.cpu().numpy()).sum() / mass.sum())
        return -_to_scipy(operator.W), mass, t_eff
    if isinstance(operator, CotanLaplacian):
        mass = operator.mass.detach().cpu().double().numpy()
        return -(sp.diags(mass) @ _to_scipy(operator.matrix)).tocsr(), mass, None
    raise TypeError(
        "`operator` must be a symmetric LocalizedLBO or a CotanLaplacian (or pass a mesh: "
        f"eigs(vertices, faces, k=k)), got {type(operator).__name__}"
    )


def _is_operator(x: Any) -> bool:
    return isinstance(x, (LocalizedLBO, CotanLaplacian, SparseOperator))


def _check_k(k: Any, n: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k < n:
        raise ValueError(f"`k` must be an integer in [1, {n - 1}], got {k!r}")
    return int(k)


def eigs(
    source: Any,
    faces: Any = None,
    k: int | None = None,
    *,
    element: str = "p2",
    heat_correction: bool = True,
    tol: float = 1e-10,
    progress: bool | None = None,
    cluster_gap: float | None = None,
) -> Eigenbasis:
    """The k smallest eigenpairs of -Delta: of a mesh (high order) or of an operator's pencil.

    ``eigs(vertices, faces, k=k)`` (or ``eigs(mesh, k=k)`` for a trimesh / LoadedMesh) solves
    isoparametric quadratic elements on the mesh (edge nodes placed on the surface by local fits,
    :mod:`torch_lbo.fem`): eigenvalue errors O(h^3) on any triangulation, 45-1,000x below cotan's
    at the same vertices (docs/spectral.md). Eigenvectors are returned at the vertices,
    orthonormal in ``mass`` (the integral of each vertex's hat function). ``element="p1"`` gives
    the linear basis of :func:`torch_lbo.diffusion_operator` instead.

    ``eigs(operator, k)`` returns the operator's own basis: a symmetric LocalizedLBO (W psi =
    -lambda M psi) or a CotanLaplacian.

    Every result is certified: the returned values are the k smallest of the pencil, whatever
    multiplicity k cuts through (Sylvester's inertia of an LDL^T factorization at a shift above
    them; more pairs are asked for until it agrees). If that fails a RuntimeWarning says so and
    ``certified`` is False.

    Parameters
    ----------
    source : (V, 3) vertices (array or tensor), a mesh object, or an operator
    faces : (F, 3) faces (with vertices), or k (with an operator: ``eigs(op, k)``)
    k : int, number of eigenpairs, 1 <= k < V
    element : ``"p2"`` (default) or ``"p1"`` (the compact linear operator), for a mesh
    heat_correction : bool
        For eq. (14)'s symmetric operator only, a finite-time difference quotient of the heat
        semigroup, L ~ (e^{t Delta} - I) / t, whose eigenvalues are mu = (1 - e^{-t lambda}) / t:
        lambda = -ln(1 - t mu) / t with t the mass-weighted mean of t_x is returned (exact for a
        uniform t on a flat surface). Ignored for operators without a kernel time.
    tol : float, ARPACK tolerance
    progress : bool or None
        A tqdm counter of the shift-invert solves; None shows it for k >= 100.
    cluster_gap : float or None
        None returns exactly k pairs. A number g returns the first c >= k of them that end at a
        gap lambda_c - lambda_{c-1} >= g lambda_c / c (g mean level spacings, Weyl's law), at most
        k + max(8, k // 4): a basis that never cuts a near-degenerate cluster, whose members a
        remeshing rotates into one another (0.2 is what ``interop.diffusionnet`` uses).

    Returns
    -------
    Eigenbasis
        ``evals, evecs = eigs(...)`` unpacks it; ``.mass``, ``.raw_evals``, ``.certified`` stay attributes.
    """
    from tqdm.auto import tqdm

    if _is_operator(source):
        if k is None:
            k = faces
        elif faces is not None:
            raise TypeError("eigs(operator, k): pass k once (positionally or as k=)")
        return _operator_eigs(source, k, heat_correction, tol, progress, cluster_gap)
    if k is None:
        raise TypeError("eigs(vertices, faces, k=k): `k` is required")
    if element not in ("p2", "p1"):
        raise ValueError(f"`element` must be 'p2' or 'p1', got {element!r}")
    if element == "p1":
        from .module import diffusion_operator

        return _operator_eigs(diffusion_operator(source, faces), k, heat_correction, tol, progress, cluster_gap)
    from .fem.basis import p2_eigenbasis
    from .mesh.checks import check_mesh, mesh_arrays

    v, f = check_mesh(*mesh_arrays(source, faces))
    k = _check_k(k, v.shape[0])
    start = time.perf_counter()
    disable = (k < 100) if progress is None else not progress
    with tqdm(desc=f"eigs P2 (k={k})", unit="solve", disable=disable, leave=False) as bar:
        basis = p2_eigenbasis(v, f, k, tol=tol, bar=bar, cluster_gap=cluster_gap)
    log.info(
        "eigs: %d P2 eigenpairs of a %d-vertex mesh in %.2f s",
        basis.values.size,
        v.shape[0],
        time.perf_counter() - start,
    )
    vals = torch.from_numpy(basis.values)
    return Eigenbasis(
        vals, torch.from_numpy(basis.vectors), torch.from_numpy(basis.weights), vals.clone(), basis.certified, "p2"
    )


def _operator_eigs(
    operator: Any, k: Any, heat_correction: bool, tol: float, progress: bool | None, cluster_gap: float | None
) -> Eigenbasis:
    """The operator's own basis (:func:`eigs` with an operator)."""
    from tqdm.auto import tqdm

    from .fem.pencil import smallest_eigenpairs, weyl_estimate

    a, mass, t_eff = _stiffness_and_mass(operator)
    n = a.shape[0]
    k = _check_k(k, n)
    start = time.perf_counter()
    disable = (k < 100) if progress is None else not progress
    with tqdm(desc=f"eigs (k={k})", unit="solve", disable=disable, leave=False) as bar:
        weyl = weyl_estimate(k, mass.sum())
        solution = smallest_eigenpairs(
            a, sp.diags(mass).tocsc(), k, tol=tol, bar=bar, lambda_k_estimate=weyl, cluster_gap=cluster_gap
        )
    vals = np.maximum(solution.values, 0.0)  # -W is positive semi-definite: negatives are rounding
    raw = vals.copy()
    if heat_correction and t_eff is not None:
        arg = t_eff * vals
        bad = arg >= 0.99
        if bad.any():
            warnings.warn(
                f"{int(bad.sum())} eigenvalue(s) are near the operator's ceiling 1/t: left uncorrected",
                stacklevel=3,
            )
        vals = np.where(bad, vals, -np.log1p(-np.minimum(arg, 0.99)) / t_eff)
    log.info("eigs: %d eigenpairs of a %d-vertex operator in %.2f s", vals.size, n, time.perf_counter() - start)
    return Eigenbasis(
        torch.from_numpy(vals),
        torch.from_numpy(solution.vectors),
        torch.from_numpy(mass),
        torch.from_numpy(raw),
        solution.certified,
        "operator",
    )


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
