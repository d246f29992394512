r"""DiffusionNet's operator tuple from torch_lbo's operators: :func:`get_operators`, in its conventions.

DiffusionNet (Sharp, Attaiki, Crane & Ovsjanikov, ACM TOG 41 (2022), ``nmwsharp/diffusion-net``)
feeds its model ``frames, massvec, L, evals, evecs, gradX, gradY`` from
``diffusion_net.geometry.get_operators`` (cotan, vertex areas, scipy's eigsh, a one-ring
least-squares gradient). :func:`get_operators` returns the same seven tensors, same shapes,
dtypes, signs and sparse layout, from torch_lbo: the compact diffusion operator, the high-order
(P2) eigenbasis and the local fit's consistent gradient. Conventions (docs/diffusionnet.md):

- ``L`` = -W, DiffusionNet's sign: the *weak* Laplacian (stiffness, not divided by the mass),
  symmetric positive semi-definite, a coalesced sparse COO tensor (its ``torch.mm`` needs COO);
- ``massvec`` (V,): the vertex quadrature in which ``evecs`` are orthonormal (evecs^T diag(massvec)
  evecs = I), positive, summing to the area of the curved surface the quadratic elements fit
  (closer to the true area than the flat triangles': 4 pi to 0.2% on a 162-vertex icosphere);
- ``evals`` (k,) >= 0 ascending, eigenvalues of -Delta; ``evecs`` (V, k);
- ``frames`` (V, 3, 3): rows basisX, basisY, normal (DiffusionNet's frame rule on the normals);
- ``gradX``, ``gradY`` (V, V) COO: the gradient's components along basisX and basisY (the real and
  imaginary parts of DiffusionNet's complex gradient).
"""

from __future__ import annotations

import warnings
from functools import partial
from typing import Any

import numpy as np
import scipy.sparse as sp
import torch

from ..cache import _load_or_build
from ..fem.nodes import NODES_REVISION
from ..fem.pencil import completion_limit, gap_cut, weyl_estimate
from ..mesh.checks import as_numpy, as_path, check_mesh, mesh_arrays
from ..methods import user_stacklevel
from ..module import TangentGradient, diffusion_operator
from ..spectral import _stiffness_and_mass, _to_scipy, eigs, hks
from ..storage.persistence import atomic_save, cache_key

__all__ = [
    "OPERATOR_NAMES",
    "cluster_cut",
    "get_operators",
    "resolved_modes",
    "rolloff_weights",
    "scaled_hks",
    "taper_evecs",
]


#: the names, in order, of what :func:`get_operators` returns (DiffusionNet's order)
OPERATOR_NAMES = ("frames", "massvec", "L", "evals", "evecs", "gradX", "gradY")

#: a cut between modes j-1 and j is allowed where lambda_j - lambda_{j-1} >= this x the mean level
#: spacing lambda_j / j (Weyl's law): closer modes are a near-degenerate cluster, whose members a
#: remeshing rotates into one another (the sum of psi^2 over a whole cluster does not change)
CLUSTER_GAP = 0.2

#: a mode is resolved by the vertices when its eigenvector's Rayleigh quotient in the linear
#: (intrinsic Delaunay) pencil is within this of its high-order eigenvalue
RESOLVED_TOL = 0.1

#: the taper's window (:func:`rolloff_weights`), as divisors of the vertex count: weights fall from 1
#: at Weyl's eigenvalue of mode V / 24 to 0 at mode V / 8 (:func:`rolloff_weights`)
ROLLOFF = (24.0, 8.0)


def cluster_cut(evals: np.ndarray, k: int, gap: float = CLUSTER_GAP) -> int:
    """The number of modes nearest above (else below) ``k`` that ends at a gap of at least ``gap``
    mean level spacings: never inside a near-degenerate cluster. ``evals`` ascending, more than k
    of them to let a cluster be completed; k itself when no gap qualifies."""
    lam = np.asarray(evals, dtype=np.float64)
    up = gap_cut(lam, k, gap)
    if up is not None:
        return up
    j = np.arange(1, lam.size)
    ok = np.diff(lam) >= gap * np.maximum(lam[1:], 1e-300) / j  # ok[c - 1]: gap_cut's rule at c
    down = [c for c in range(k - 1, 0, -1) if ok[c - 1]]
    return down[0] if down else k


def _as_float64(x: Any) -> np.ndarray:
    return x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64)


def _as_csr(matrix: Any) -> sp.csr_matrix:
    """A float64 scipy CSR matrix from a scipy matrix or a torch sparse (COO / CSR) or dense tensor."""
    if isinstance(matrix, torch.Tensor):
        return sp.csr_matrix(_as_float64(matrix)) if matrix.layout == torch.strided else _to_scipy(matrix)
    return sp.csr_matrix(matrix, dtype=np.float64)


def resolved_modes(evals: Any, evecs: Any, stiffness: Any, mass: Any, tol: float = RESOLVED_TOL) -> int:
    """How many leading modes the vertices resolve: the first mode i >= 1 whose eigenvector's
    Rayleigh quotient in the linear pencil (``stiffness`` -W, ``mass``) differs from its high-order
    eigenvalue by more than ``tol`` (relative) ends the count.

    Parameters
    ----------
    evals : (k,), evecs : (V, k), stiffness : (V, V), mass : (V,): numpy / scipy or torch (the
        tuple of :func:`get_operators` as it is: ``resolved_modes(evals, evecs, L, massvec)``)
    """
    lam, vec, m = _as_float64(evals), _as_float64(evecs), _as_float64(mass)
    k_mat = _as_csr(stiffness)
    if vec.ndim != 2 or vec.shape != (m.shape[0], lam.shape[0]) or k_mat.shape != (m.shape[0],) * 2:
        raise ValueError(
            f"resolved_modes: evecs {vec.shape} must be (V, k) for mass (V,) = {m.shape}, evals (k,) = "
            f"{lam.shape} and stiffness (V, V), got stiffness {k_mat.shape}"
        )
    rq = np.einsum("vk,vk->k", vec, k_mat @ vec) / np.einsum("vk,v,vk->k", vec, m, vec)
    bad = np.flatnonzero((np.abs(rq - lam) > tol * np.abs(lam)) & (np.arange(lam.size) > 0))
    return int(bad[0]) if bad.size else int(lam.size)


def rolloff_weights(
    evals: torch.Tensor, n_vertices: int, area: float, window: tuple[float, float] = ROLLOFF
) -> torch.Tensor:
    """The taper of ``get_operators(..., taper=True)`` (:func:`taper_evecs`): per-mode weights
    (k,) that fall, as cos^2 in lambda, from 1 at Weyl's eigenvalue of mode V / window[0] to 0 at
    that of mode V / window[1]: lambda_j ~ 4 pi j / area (Weyl's law for a surface of that area).

    The weights depend on the vertex count and the area only, not on which modes a meshing happens
    to resolve: every meshing of a surface at a given vertex count weights the same part of the
    spectrum (a per-mesh count, :func:`resolved_modes`, changes from one meshing to the next and
    moves the features with it). The default window, modes V/24 .. V/8 (27 .. 80 at 642
    vertices), spans the resolved counts measured on the remeshing benchmark's meshings of 642
    vertices (27-64, docs/diffusionnet.md).
    """
    lo_div, hi_div = (float(x) for x in window)
    if not (np.isfinite(lo_div) and np.isfinite(hi_div) and lo_div > hi_div > 0):
        raise ValueError(f"`window` must be two divisors of V, the first the larger (modes V/a .. V/b), got {window!r}")
    if not (np.isfinite(area) and area > 0) or int(n_vertices) < 1:
        raise ValueError(f"rolloff_weights needs a positive area and vertex count, got area={area!r}, V={n_vertices!r}")
    lo, hi = (weyl_estimate(int(n_vertices) / d, area) for d in (lo_div, hi_div))
    x = ((evals - lo) / (hi - lo)).clamp(0, 1)
    # exactly 0 from hi on (cos(pi/2)^2 is 3.7e-33 in floating point)
    return torch.where(x < 1, torch.cos(0.5 * torch.pi * x) ** 2, torch.zeros_like(x))


def taper_evecs(evals: torch.Tensor, evecs: torch.Tensor, massvec: torch.Tensor) -> torch.Tensor:
    """The eigenvectors with mode j scaled by sqrt(w_j), w = :func:`rolloff_weights` (evals, V,
    area = massvec.sum()): (V, k), evecs^T diag(massvec) evecs = diag(w) (no longer orthonormal).

    Through DiffusionNet's spectral diffusion (``to_basis`` then ``from_basis``, unchanged) mode j
    then enters with weight w_j e^{-lambda_j t} instead of e^{-lambda_j t}: the top modes, which the
    vertices sample differently on every meshing, fade out by a rule of the vertex count alone.
    """
    w = rolloff_weights(evals.to(torch.float64), evecs.shape[-2], float(massvec.to(torch.float64).sum()))
    return evecs * w.sqrt().to(evecs.dtype)


def scaled_hks(
    evals: torch.Tensor, evecs: torch.Tensor, massvec: torch.Tensor, count: int = 16, *, resolved: int | None = None
) -> torch.Tensor:
    """HKS at DiffusionNet's times (``compute_hks_autoscale``: logspace(-2, 0, count)), each time
    divided by its mean over the surface: every channel is about 1, where the raw HKS is dominated
    by its shortest time, and the scale depends on the surface, not on its meshing. (V, count).

    HKS(x, t) = sum_i e^{-lambda_i t} psi_i(x)^2 / (sum_y m_y sum_i e^{-lambda_i t} psi_i(y)^2 / sum_y m_y),

    m = ``massvec``. For mass-orthonormal evecs the mean is the heat trace over the area,
    sum_i e^{-lambda_i t} / area; for the tapered ones of ``get_operators(..., taper=True)``
    (:func:`taper_evecs`) the HKS is the tapered sum sum_i w_i e^{-lambda_i t} psi_i^2 and its mean
    sum_i w_i e^{-lambda_i t} / area, the same scaling.

    ``resolved``: sum over the first ``resolved`` modes only, e.g.
    ``resolved_modes(evals, evecs, L, massvec)``: the modes the vertices do not resolve differ from
    one meshing to the next, and at the shortest times they dominate the sum. Measured with
    DiffusionNet at 642 vertices (docs/diffusionnet.md) it lowers a regression's meshing
    dependence (random / regular 1.6 -> 1.25-1.31) by raising the error on the training meshing,
    not by lowering the others: a k_eig every meshing resolves is what transfers (1.01).
    """
    if resolved is not None:
        if isinstance(resolved, bool) or int(resolved) != resolved or not 1 <= resolved:
            raise ValueError(f"`resolved` must be a positive integer (a number of modes), got {resolved!r}")
        evals, evecs = evals[..., : int(resolved)], evecs[..., : int(resolved)]
    times = torch.logspace(-2, 0, count, dtype=evals.dtype, device=evals.device)
    raw = hks(evals, evecs, times)  # (V, T)
    mean = (massvec[..., :, None] * raw).sum(-2, keepdim=True) / massvec.sum(-1)[..., None, None]
    return raw / mean


def _coo_record(matrix: sp.spmatrix) -> dict[str, torch.Tensor]:
    """A scipy matrix as plain tensors (what the cache stores: loadable with ``weights_only``)."""
    m = matrix.tocoo()
    index = torch.from_numpy(np.vstack([m.row, m.col]).astype(np.int64))
    return {"index": index, "values": torch.from_numpy(m.data.astype(np.float64)), "shape": torch.tensor(m.shape)}


def _coo(record: dict[str, torch.Tensor], dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """DiffusionNet's layout: a coalesced sparse COO tensor."""
    shape = tuple(int(s) for s in record["shape"])
    coo = torch.sparse_coo_tensor(record["index"], record["values"].to(dtype), shape, check_invariants=False)
    return coo.coalesce().to(device)


def _read_record(path) -> dict:
    """A cached tuple (plain tensors); ValueError on a corrupt or foreign file (then rebuilt)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated, corrupt or foreign: torch raises many kinds
        raise ValueError(f"{path.name} is not a readable tuple file ({type(exc).__name__}: {exc})") from exc


def _too_many(k_eig: int, n: int) -> ValueError:
    return ValueError(
        f"`k_eig`={k_eig} is more eigenvectors than this {n}-vertex mesh can carry: the high-order modes are "
        "linearly dependent at its vertices. Use a smaller k_eig (a mesh resolves about V / 8 modes) or a finer mesh"
    )


def _compute(v: np.ndarray, f: np.ndarray, k_eig: int, normals: np.ndarray | None, complete: bool) -> dict:
    """The tuple in float64 numpy / scipy, and what the library says of the mesh's modes."""
    n = v.shape[0]
    op = diffusion_operator(v, f)
    stiffness = _stiffness_and_mass(op)[0]
    stiffness = (stiffness + stiffness.T) * 0.5  # symmetric to the last bit
    grad = TangentGradient(v, f, normals=normals)
    out = {"frames": grad.frames, "L": _coo_record(stiffness)}
    for name, comp in (("gradX", grad.grad_x), ("gradY", grad.grad_y)):
        out[name] = _coo_record(_to_scipy(comp.csr))
    if k_eig > 0:
        # with completion the solver itself ends the basis at the first gap from k_eig on
        # (cluster_cut's rule), at most k_eig + k_eig / 4 pairs
        try:
            basis = eigs(v, f, k=k_eig, cluster_gap=CLUSTER_GAP if complete else None)
        except np.linalg.LinAlgError:
            if not complete:
                raise _too_many(k_eig, n) from None
            try:  # no room for the completion: k_eig itself, cut down to the nearest gap below
                basis = eigs(v, f, k=k_eig)
            except np.linalg.LinAlgError:
                raise _too_many(k_eig, n) from None
        lam, vec, mass = basis.evals.numpy(), basis.evecs.numpy(), basis.mass.numpy()
        # fewer than the limit: the solver stopped at a gap; the limit: no gap up to it, so cut
        # down to the nearest gap below k_eig
        full = lam.size >= completion_limit(k_eig)
        keep = (cluster_cut(lam, k_eig) if full else lam.size) if complete else k_eig
        resolved = resolved_modes(lam[:keep], vec[:, :keep], stiffness, mass)
        lam, vec, mass = lam[:keep], vec[:, :keep], mass
    else:
        lam, vec, mass, resolved = np.zeros(0), np.zeros((n, 0)), op.mass.numpy(), 0
    out.update(evals=torch.from_numpy(lam.copy()), evecs=torch.from_numpy(vec.copy()), massvec=torch.from_numpy(mass))
    out["resolved"] = torch.tensor(resolved)
    return out


def get_operators(
    verts: Any,
    faces: Any,
    k_eig: int = 128,
    normals: Any = None,
    *,
    cache_dir: Any = None,
    complete_clusters: bool = True,
    taper: bool = False,
    dtype: torch.dtype | None = None,
) -> tuple[torch.Tensor, ...]:
    """DiffusionNet's ``(frames, massvec, L, evals, evecs, gradX, gradY)`` from torch_lbo's operators.

    Parameters
    ----------
    verts : (V, 3) tensor or array; faces : (F, 3) integer tensor or array
    k_eig : int, eigenpairs asked for (DiffusionNet's default 128); with ``complete_clusters`` the
        basis ends at the nearest gap between modes (:func:`cluster_cut`): a near-degenerate
        cluster that k_eig would cut is completed (a few more pairs), or left out when no gap
        follows within k_eig / 4. A ``UserWarning`` says when k_eig asks for more modes than the
        vertices resolve (:func:`resolved_modes`).
    normals : (V, 3), optional: the frames' normals (default: the local fit's surface normals)
    taper : bool, default False: return :func:`taper_evecs` (evals, evecs, massvec), mode j scaled by
        sqrt(w_j) with weights rolling off by the vertex count (:func:`rolloff_weights`, modes V/24
        .. V/8): DiffusionNet's spectral diffusion then weights mode j by w_j, the same way on every
        meshing of a vertex count. evecs are then *not* orthonormal (evecs^T M evecs = diag(w)),
        and the warning about unresolved modes is not given (the taper is its remedy).
        Measured with DiffusionNet's model at 642 vertices, k_eig = 128 (docs/diffusionnet.md): the
        regression error falls on every meshing and random-point / regular goes 1.61 -> 1.31.
    cache_dir : folder for the tuple, keyed by the mesh, k_eig, normals and options (``~`` and
        environment variables expanded); None computes every time
    dtype : the returned floating dtype; default ``verts``' if it is a floating tensor, else float32
        (DiffusionNet's models are float32). Tensors go to ``verts``' device.

    Returns
    -------
    frames (V, 3, 3), massvec (V,), L (V, V) sparse COO, evals (k,), evecs (V, k), gradX, gradY
    (V, V) sparse COO: DiffusionNet's shapes, dtypes, signs and layout (module docstring).
    """
    device = verts.device if isinstance(verts, torch.Tensor) else torch.device("cpu")
    if dtype is None:
        dtype = verts.dtype if isinstance(verts, torch.Tensor) and verts.is_floating_point() else torch.float32
    v, f = check_mesh(*mesh_arrays(verts, faces))
    if not isinstance(taper, bool):
        raise ValueError(f"`taper` must be True or False, got {taper!r}")
    if isinstance(k_eig, bool) or int(k_eig) != k_eig or not 0 <= k_eig < v.shape[0]:
        raise ValueError(f"`k_eig` must be an integer in [0, V) = [0, {v.shape[0]}), got {k_eig!r}")
    k_eig = int(k_eig)
    if normals is not None:
        normals = np.asarray(as_numpy(normals, "normals"), dtype=np.float64)
    path = None
    if cache_dir is not None:
        fields = {"diffusionnet": 1, "k_eig": k_eig, "normals": normals, "complete": bool(complete_clusters)}
        fields["nodes"] = NODES_REVISION  # a tuple cached with other P2 edge nodes is built again
        path = as_path(cache_dir, "cache_dir") / f"diffusionnet-{cache_key(v, f, fields)}.pt"
    compute = partial(_compute, v, f, k_eig, normals, complete_clusters)
    record = compute() if path is None else _load_or_build(path, _read_record, compute, atomic_save)
    resolved = int(record["resolved"])
    if k_eig and resolved < k_eig and not taper:  # the taper is the answer to this warning
        warnings.warn(
            f"k_eig={k_eig} asks for more modes than this {v.shape[0]}-vertex mesh resolves (about "
            f"{resolved}: beyond that the vertices sample the eigenvectors by more than "
            f"{RESOLVED_TOL:.0%} in the Rayleigh quotient); the top modes differ from one meshing to the next. "
            f"Use k_eig <= {resolved}, taper=True (rolls the top modes off the same way on every meshing), "
            "or a finer mesh",
            UserWarning,
            stacklevel=user_stacklevel(),
        )
    if taper:  # after the cache: the file holds the orthonormal basis, whatever the option
        record = record | {"evecs": taper_evecs(record["evals"], record["evecs"], record["massvec"])}
    dense = {k: record[k].to(device=device, dtype=dtype) for k in ("frames", "massvec", "evals", "evecs")}
    sparse = {k: _coo(record[k], dtype, device) for k in ("L", "gradX", "gradY")}
    both = dense | sparse
    return tuple(both[k] for k in OPERATOR_NAMES)
