"""PyTorch Geometric: the operator, mass and eigenbasis of a ``Data(pos, face)``, and their batched applies.

:class:`LaplacianTransform` is a ``BaseTransform`` (use it as a dataset's ``pre_transform``: it
builds once, in float64, and the dataset stores the result). It adds, with ``name="lbo"``:

- ``lbo_index`` (2, nnz) int64 and ``lbo_weight`` (nnz,): the operator L (rows, columns, values);
- ``lbo_mass`` (V,): the operator's lumped mass; ``lbo_bounded`` (1,) bool: whether its spectrum
  cannot grow (the method's record: True for the diffusion methods);
- ``evals`` (1, k), ``evecs`` (V, k), ``basis_mass`` (V,): the eigenbasis of -Delta, evecs
  orthonormal in basis_mass (``k_eig=0`` leaves them out);
- ``grad_index`` (2, nnz), ``grad_weight`` (nnz, 3) and ``surface_normal`` (V, 3): the local fit's
  tangent gradient (:class:`torch_lbo.TangentGradient`) as 3-vectors, ``apply_operator(batch, x,
  "grad")`` -> (N, 3, C), and the fitted surface's normals (``gradient=False`` leaves them out).

PyG's own batching does the rest, by key name (its documented default, which
tests/test_interop_pyg.py checks on the installed version): a key containing ``"index"`` is
concatenated along its last dimension and offset by each graph's ``num_nodes``, so
``batch.lbo_index`` is the block-diagonal operator of the batch; every other key is concatenated
along dim 0, so ``batch.evals`` is (B, k) and ``batch.evecs`` (N, k). No ``Data`` subclass is
needed: a processed dataset is plain ``Data`` and loads without importing torch_lbo.

The batched applies take a ``Data`` or a ``Batch`` (``DataLoader``'s): :func:`apply_operator`
(N, C) -> (N, C), differentiable in x; :func:`to_basis` (N, C) -> (B, k, C) and
:func:`from_basis` per graph (by ``batch.ptr``); :func:`heat_diffusion`; :func:`batch_operator`,
the batch's block-diagonal :class:`~torch_lbo.storage.operator.SparseOperator`; and
:class:`BatchDiffusion`, a layer with learnable times.

Needs the ``pyg`` extra: ``pip install 'torch-lbo[pyg]'`` (docs/pyg.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import torch

try:
    from torch_geometric.transforms import BaseTransform
except ImportError as exc:  # pragma: no cover - the extra is installed wherever the tests run
    raise ImportError(
        "torch_lbo.interop.pyg needs torch-geometric: pip install 'torch-lbo[pyg]' "
        f"(or pip install torch-geometric); importing it failed with: {exc}"
    ) from exc

from ..cache import cached_eigenbasis
from ..methods import DEFAULT_DIFFUSION_METHOD, METHODS, BuildOptions
from ..module import LocalizedLBO, TangentGradient, diffusion_operator
from ..nn import LaplacianDiffusion
from ..spectral import eigs
from ..storage.operator import SparseOperator

__all__ = [
    "BatchDiffusion",
    "BatchOperator",
    "LaplacianTransform",
    "apply_operator",
    "batch_operator",
    "from_basis",
    "heat_diffusion",
    "to_basis",
]

#: dtypes the transform stores in when ``dtype=None`` and ``pos`` has another one
_STORED = (torch.float32, torch.float64)


def _mesh_arrays(data: Any) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, 3) int64 faces of a ``Data(pos, face)``, with errors naming the fix."""
    pos = getattr(data, "pos", None)
    if not isinstance(pos, torch.Tensor):
        raise ValueError("LaplacianTransform needs `data.pos`, the (V, 3) vertex positions, as a tensor")
    if pos.dim() != 2 or pos.shape[1] != 3 or not pos.is_floating_point():
        raise ValueError(f"`data.pos` must be a (V, 3) floating tensor, got {tuple(pos.shape)} {pos.dtype}")
    face = getattr(data, "face", None)
    if face is None:
        raise ValueError(
            "LaplacianTransform needs `data.face`, the (3, F) triangles (PyG's layout): a point cloud has "
            "none, and FaceToEdge drops them unless remove_faces=False (put LaplacianTransform before it)"
        )
    if not isinstance(face, torch.Tensor) or face.is_floating_point() or face.is_complex() or face.dtype == torch.bool:
        raise TypeError(
            f"`data.face` must be an integer tensor of shape (3, F), got {type(face).__name__} of dtype {getattr(face, 'dtype', None)}"
        )
    if face.dim() != 2 or face.shape[0] != 3:
        if face.dim() == 2 and face.shape[1] == 3:
            raise ValueError(
                f"`data.face` must have shape (3, F) (PyG's layout), got {tuple(face.shape)}, which is (F, 3): "
                "set data.face = face.t().contiguous()"
            )
        raise ValueError(f"`data.face` must have shape (3, F) (PyG's layout), got {tuple(face.shape)}")
    return pos.detach().cpu().double().numpy(), face.detach().cpu().t().long().numpy()


def _csr_of(op: SparseOperator) -> sp.csr_matrix:
    """An operator's (V, V) matrix as a float64 scipy CSR matrix."""
    arrays = (op.values.detach().cpu().double().numpy(), op.col_indices.cpu().numpy(), op.crow_indices.cpu().numpy())
    return sp.csr_matrix(arrays, shape=op.shape)


def _add_sparse(data: Any, name: str, components: Sequence[sp.spmatrix], dtype: torch.dtype) -> None:
    """Put (V, V) sparse matrices on ``data`` as ``{name}_index`` (2, nnz) int64 and ``{name}_weight``.

    One matrix gives ``{name}_weight`` (nnz,); c matrices (the components of a vector-valued
    operator, e.g. a gradient's x, y, z) share their union pattern and give (nnz, c), which
    :func:`apply_operator` turns into (N, c, C). The key name holds ``"index"``, so PyG offsets it.
    """
    n = int(data.num_nodes)
    keys, values = [], []
    for m in components:
        m = sp.coo_matrix(m)
        if m.shape != (n, n):
            raise ValueError(f"`{name}`: every matrix must be ({n}, {n}) (vertices by vertices), got {m.shape}")
        m.sum_duplicates()
        keys.append(m.row.astype(np.int64) * n + m.col.astype(np.int64))
        values.append(m.data)
    union = np.unique(np.concatenate(keys))  # row-major order: CSR's
    weight = np.zeros((union.size, len(components)))
    for c, (key, value) in enumerate(zip(keys, values, strict=True)):
        weight[np.searchsorted(union, key), c] = value
    data[f"{name}_index"] = torch.from_numpy(np.stack([union // n, union % n]))
    data[f"{name}_weight"] = torch.from_numpy(weight[:, 0] if len(components) == 1 else weight).to(dtype)


class LaplacianTransform(BaseTransform):
    """A PyG transform: the Laplace-Beltrami operator, its mass and an eigenbasis of ``Data(pos, face)``.

    Parameters
    ----------
    method : str
        The operator, a name of :data:`torch_lbo.METHODS`. The default, ``"intrinsic-delaunay"``
        (:func:`torch_lbo.diffusion_operator`: symmetric, spectrum that cannot grow, ~7 entries per
        row), is the one for diffusions and energies in a network; ``"fit"`` (the default of
        :class:`torch_lbo.LocalizedLBO`: consistent, 28 entries per row, weights of both signs) is
        the one for pointwise features such as L pos = 2 H n.
    k_eig : int
        Eigenpairs of :func:`torch_lbo.spectral.eigs` ``(V, F, k=k_eig, element=element)``
        (default 32; 0 for none). Every mesh needs more than ``k_eig`` vertices.
    element : ``"p2"`` (default, the high-order basis) or ``"p1"`` (the compact operator's)
    dtype : torch.dtype, optional
        What the tensors are stored in; by default ``data.pos``'s (float32 or float64). The build
        and the eigensolve are float64 whatever it is.
    cache_dir : str or Path, optional
        Keep the eigenbases in this folder (:func:`torch_lbo.cache.cached_eigenbasis`), so that
        re-processing a dataset (another ``method``, a ``force_reload``) solves nothing again.
    gradient : bool
        Also add the local fit's tangent gradient (``grad_index``, ``grad_weight`` (nnz, 3)) and
        the surface normals (``surface_normal``); default True. Give False to the second of two
        transforms (they would both write these keys).
    name : str
        The prefix of the operator's keys (``{name}_index``, ``{name}_weight``, ``{name}_mass``):
        two transforms with two names (and ``k_eig=0`` on one) put two operators on a graph. It
        must not contain ``"index"``, ``"face"`` or ``"batch"`` (PyG would offset its weights).
    **options
        Further keywords of the method (``order=`` of ``"fit"``, ...); ``rows=`` is refused.

    The transform leaves ``pos``, ``face`` and every other key as they are.
    """

    def __init__(
        self,
        method: str = DEFAULT_DIFFUSION_METHOD,
        k_eig: int = 32,
        *,
        element: str = "p2",
        dtype: torch.dtype | None = None,
        cache_dir: str | Path | None = None,
        name: str = "lbo",
        gradient: bool = True,
        **options: Any,
    ) -> None:
        if "rows" in options:
            raise ValueError("LaplacianTransform builds every row: `rows=` is not an option here")
        if isinstance(k_eig, bool) or not isinstance(k_eig, (int, np.integer)) or k_eig < 0:
            raise ValueError(f"`k_eig` must be an integer >= 0 (0: no eigenbasis), got {k_eig!r}")
        if element not in ("p2", "p1"):
            raise ValueError(f"`element` must be 'p2' or 'p1', got {element!r}")
        if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise TypeError(f"`dtype` must be a floating torch.dtype or None, got {dtype!r}")
        if not isinstance(name, str) or not name.isidentifier() or any(s in name for s in ("index", "face", "batch")):
            raise ValueError(f"`name` must be an identifier without 'index', 'face' or 'batch', got {name!r}")
        BuildOptions.create(method, dtype=torch.float64, **options)  # unknown methods and options fail here
        self.method, self.k_eig, self.element, self.dtype = method, int(k_eig), element, dtype
        self.cache_dir, self.name, self.options = cache_dir, name, dict(options)
        self.gradient = bool(gradient)

    def __repr__(self) -> str:
        # PyG compares the repr with the one a processed dataset was made with, and warns when they differ
        extra = "".join(f", {k}={v!r}" for k, v in sorted(self.options.items()))
        return (
            f"{type(self).__name__}(method={self.method!r}, k_eig={self.k_eig}, element={self.element!r}, "
            f"dtype={self.dtype}, name={self.name!r}, gradient={self.gradient}{extra})"
        )

    def _operator(self, v: np.ndarray, f: np.ndarray) -> LocalizedLBO:
        if METHODS[self.method].role == "diffusion":
            return diffusion_operator(v, f, method=self.method, dtype=torch.float64, **self.options)
        return LocalizedLBO(v, f, method=self.method, dtype=torch.float64, **self.options)

    def forward(self, data: Any) -> Any:
        v, f = _mesh_arrays(data)
        pos_dtype = data.pos.dtype
        dtype = self.dtype or (pos_dtype if pos_dtype in _STORED else torch.float32)
        op = self._operator(v, f)
        _add_sparse(data, self.name, [_csr_of(op)], dtype)
        data[f"{self.name}_mass"] = op.mass.detach().double().to(dtype)
        data[f"{self.name}_bounded"] = torch.tensor([bool(op.spectrum_bounded)])
        if self.gradient:  # 3-vectors: no per-vertex frame to carry through the batching
            grad = TangentGradient(v, f)
            _add_sparse(data, "grad", list(grad.ambient_matrices()), dtype)
            data.surface_normal = grad.frames[:, 2].to(dtype)
        if self.k_eig:
            if self.cache_dir is not None:
                basis = cached_eigenbasis(v, f, self.k_eig, cache_dir=self.cache_dir, element=self.element)
            else:
                basis = eigs(v, f, k=self.k_eig, element=self.element)
            data.evals = basis.evals.double()[None].to(dtype)
            data.evecs = basis.evecs.double().to(dtype)
            data.basis_mass = basis.mass.double().to(dtype)
        return data


def _get(data: Any, key: str) -> torch.Tensor:
    value = data[key] if key in data else None
    if not isinstance(value, torch.Tensor):
        hint = " (k_eig > 0)" if key in ("evals", "evecs", "basis_mass") else ""
        raise ValueError(f"`data` has no `{key}`: apply torch_lbo.interop.pyg.LaplacianTransform{hint} to it first")
    return value


def _check_features(x: Any, n: int, what: str = "x") -> None:
    if not isinstance(x, torch.Tensor) or not x.is_floating_point():
        raise TypeError(f"`{what}` must be a floating torch.Tensor")
    if x.dim() not in (1, 2) or x.shape[0] != n:
        raise ValueError(
            f"`{what}` must have shape (N,) or (N, C) with N={n} (the batch's nodes), got {tuple(x.shape)}"
        )


def _graph_sizes(data: Any, n: int) -> list[int]:
    """Nodes of every graph of a Batch (from ``ptr``), or [n] for a single Data."""
    ptr = data["ptr"] if "ptr" in data else None
    sizes = ptr.diff().tolist() if isinstance(ptr, torch.Tensor) else [n]
    if sum(sizes) != n:
        raise ValueError(f"`data.ptr` covers {sum(sizes)} nodes, but the batch has {n}")
    return sizes


def apply_operator(data: Any, x: torch.Tensor, name: str = "lbo") -> torch.Tensor:
    """L x over a Data or a Batch: ``out[i] = sum_j L_ij x[j]``, block-diagonal across graphs.

    Parameters
    ----------
    data : a ``Data`` or ``Batch`` with ``{name}_index`` and ``{name}_weight`` (LaplacianTransform)
    x : (N,) or (N, C) floating tensor, N = ``data.num_nodes``
    name : the operator's key prefix

    Returns
    -------
    x's shape, in x's dtype and on its device (a (nnz, c) weight gives (N, c) or (N, c, C));
    differentiable in x (a gather and an ``index_add``, no sparse tensor: any device; on CUDA the
    ``index_add`` accumulates with atomics, so the last bits can differ from run to run).
    """
    index, weight = _get(data, f"{name}_index"), _get(data, f"{name}_weight")
    n = int(data.num_nodes)
    _check_features(x, n)
    index = index.to(x.device)
    w = weight.to(device=x.device, dtype=x.dtype)
    gathered = x.index_select(0, index[1])  # (nnz,) or (nnz, C)
    trailing = [1] * (x.dim() - 1)
    if w.dim() == 1:
        contrib = w.reshape(-1, *trailing) * gathered
    else:
        contrib = w.reshape(*w.shape, *trailing) * gathered.unsqueeze(1)
    return contrib.new_zeros((n, *contrib.shape[1:])).index_add(0, index[0], contrib)


def to_basis(data: Any, x: torch.Tensor) -> torch.Tensor:
    """The coefficients Psi_b^T M_b x_b of every graph b: (N,) -> (B, k), (N, C) -> (B, k, C).

    The batch's basis is block-diagonal (``evecs`` (N, k) concatenated, ``basis_mass`` (N,)); each
    graph is one matmul over its own nodes (``batch.ptr``), so memory is that of x. Differentiable in x.
    """
    n = int(data.num_nodes)
    _check_features(x, n)
    evecs, mass = _get(data, "evecs").to(x), _get(data, "basis_mass").to(x)
    sizes = _graph_sizes(data, n)
    x2 = x if x.dim() == 2 else x[:, None]
    parts = [
        e.T @ (m[:, None] * f) for e, m, f in zip(evecs.split(sizes), mass.split(sizes), x2.split(sizes), strict=True)
    ]
    out = torch.stack(parts)
    return out if x.dim() == 2 else out[..., 0]


def from_basis(data: Any, coef: torch.Tensor) -> torch.Tensor:
    """Node values Psi_b c_b of every graph b: (B, k) -> (N,), (B, k, C) -> (N, C); differentiable."""
    n = int(data.num_nodes)
    evecs = _get(data, "evecs")
    sizes = _graph_sizes(data, n)
    if not isinstance(coef, torch.Tensor) or coef.dim() not in (2, 3) or coef.shape[:2] != (len(sizes), evecs.shape[1]):
        shape = tuple(coef.shape) if isinstance(coef, torch.Tensor) else type(coef).__name__
        raise ValueError(
            f"`coef` must have shape (B, k) or (B, k, C) with B={len(sizes)}, k={evecs.shape[1]}, got {shape}"
        )
    c3 = coef if coef.dim() == 3 else coef[..., None]
    out = torch.cat([e @ c for e, c in zip(evecs.to(coef).split(sizes), c3.unbind(0), strict=True)])
    return out if coef.dim() == 3 else out[:, 0]


def heat_diffusion(data: Any, x: torch.Tensor, t: Any) -> torch.Tensor:
    """e^{t Delta} x per graph in its eigenbasis, Psi e^{-lambda t} Psi^T M x; t a float or (C,) per channel.

    The batched :func:`torch_lbo.spectral.heat_diffusion`: x's shape, differentiable in x (and in t).
    """
    evals = _get(data, "evals").to(x)
    t = torch.as_tensor(t, dtype=x.dtype, device=x.device)
    coef = to_basis(data, x if x.dim() == 2 else x[:, None])  # (B, k, C)
    coef = coef * torch.exp(-evals[:, :, None] * t)
    out = from_basis(data, coef)
    return out if x.dim() == 2 else out[:, 0]


class BatchOperator(SparseOperator):
    """The block-diagonal (N, N) operator of a Data or Batch, as a :class:`SparseOperator` (``op(x)``).

    What :func:`batch_operator` returns. ``spectrum_bounded`` is every graph's ``{name}_bounded``
    (the method's record, not the rounded values: an intrinsic Delaunay weight can round to -1e-15),
    or decided from the values when the batch has no such key; so the default operator drives
    ``torch_lbo.nn.LaplacianDiffusion`` and ``"fit"`` is refused. ``mass`` (N,) holds ``{name}_mass``.
    """

    def __init__(
        self,
        index: torch.Tensor,
        weight: torch.Tensor,
        n: int,
        mass: torch.Tensor | None = None,
        bounded: bool | None = None,
    ) -> None:
        super().__init__()
        matrix = torch.sparse_coo_tensor(index.detach().cpu(), weight.detach().cpu(), (n, n), check_invariants=False)
        self._register_coo(matrix, np.arange(n), n)
        if mass is not None:
            self.register_buffer("mass", mass.detach().cpu())
        self._known_bounded = bounded

    @property
    def spectrum_bounded(self) -> bool:
        """The graphs' own flags when the batch carries them, else :class:`SparseOperator`'s test of the values."""
        return super().spectrum_bounded if self._known_bounded is None else self._known_bounded


def batch_operator(data: Any, name: str = "lbo") -> BatchOperator:
    """The operator of a Data or Batch as a :class:`BatchOperator` on the weights' device and in their dtype."""
    weight = _get(data, f"{name}_weight")
    if weight.dim() != 1:
        raise ValueError(f"`{name}` has {weight.shape[1]} components: use apply_operator(data, x, {name!r})")
    mass = data[f"{name}_mass"] if f"{name}_mass" in data else None
    flags = data[f"{name}_bounded"] if f"{name}_bounded" in data else None
    bounded = None if flags is None else bool(torch.as_tensor(flags).all())
    op = BatchOperator(_get(data, f"{name}_index"), weight, int(data.num_nodes), mass, bounded)
    return op.to(weight.device)


class BatchDiffusion(torch.nn.Module):
    """Learnable per-channel diffusion of the node features of a PyG batch: e^{t_c Delta} x.

    Parameters
    ----------
    channels, init_time, max_steps : as :class:`torch_lbo.nn.LaplacianDiffusion` (whose times it holds)
    spectral : bool
        True (default): in each graph's eigenbasis (``evals``, ``evecs``; cost independent of t).
        False: explicit substeps of the operator ``{name}`` (:func:`batch_operator`, built at
        every forward), which must have a spectrum that cannot grow (the default method's).
    name : the operator's key prefix (explicit path)

    Forward: ``layer(x, batch)`` with x (N, C) -> (N, C).
    """

    def __init__(
        self, channels: int, init_time: float = 1e-3, *, spectral: bool = True, max_steps: int = 32, name: str = "lbo"
    ) -> None:
        super().__init__()
        self.diffusion = LaplacianDiffusion(channels, init_time, max_steps)
        self.spectral, self.name = bool(spectral), name

    @property
    def time(self) -> torch.Tensor:
        """(C,) the current diffusion times."""
        return self.diffusion.time

    def forward(self, x: torch.Tensor, data: Any) -> torch.Tensor:
        if self.spectral:
            return heat_diffusion(data, x, self.time.to(x))
        return self.diffusion(x, operator=batch_operator(data, self.name))
