"""The one storage class of every operator: :class:`SparseOperator`, CSR buffers applied as ``op(f)``.

It owns the CSR buffers (``crow_indices``, ``col_indices``, ``values``, ``rows``), the cache of
casts to the features' dtype and device, the transposed matrix for the backward (through
:class:`torch_lbo.storage.sparse_apply.CSRPair`, built at the first backward) and the dense gather path
that ``torch.compile`` uses. :class:`torch_lbo.LocalizedLBO`, the baselines and the packed
batches of :mod:`torch_lbo.nn` are all SparseOperators, so every operator is called the same way.
"""

from __future__ import annotations

import numpy as np
import torch

from .sparse_apply import CSRPair, csr_matmul, csr_tensor, index_dtype_for

__all__ = ["HALF_DTYPES", "CSROperator", "SparseOperator"]

#: Feature dtypes applied through float32 and returned in their own dtype: the CPU sparse kernels
#: (MKL) have no half-precision path, and a float32 accumulation is what a half-precision user
#: wants anyway (the sums run over ~40-1,000 terms).
HALF_DTYPES = (torch.float16, torch.bfloat16)


class SparseOperator(torch.nn.Module):
    """A fixed sparse (R, V) operator on vertex functions, applied as ``op(f)``.

    Stored as three CSR buffers (``.to()`` and ``state_dict`` carry them): ``crow_indices``
    (R+1,), ``col_indices`` (nnz,) and ``values`` (nnz,), the indices int32 while nnz < 2**31
    (else int64). At rest that is 4 + 8 = 12 bytes per entry in float64, 8 in float32.
    ``op.matrix`` (COO) and ``op.csr`` are built from them on demand.

    Applying it: on the CPU and on CUDA through the CSR buffers (MKL / cuSPARSE) and, for the
    backward, their transpose, built on the first backward and cached: forward and backward are
    the same kernel, ~10-40x faster than COO ``torch.sparse.mm`` (docs/performance.md). Casts are
    made once per (dtype, device) and cached until the module is moved. float16 and bfloat16
    features are applied in float32 and returned in their own dtype.
    """

    crow_indices: torch.Tensor
    col_indices: torch.Tensor
    values: torch.Tensor
    rows: torch.Tensor
    n_vertices: int

    def __init__(self) -> None:
        super().__init__()
        self._cast: dict[tuple[torch.dtype, torch.device], CSRPair] = {}

    def _register_csr(
        self, indptr: np.ndarray, cols: np.ndarray, values: torch.Tensor, rows: np.ndarray, n_vertices: int
    ) -> None:
        """Register the CSR buffers; ``cols`` sorted within each row, ``values`` already in the stored dtype."""
        index_dtype = index_dtype_for(len(cols), len(indptr) - 1, n_vertices)
        self.register_buffer("crow_indices", torch.as_tensor(np.asarray(indptr)).to(index_dtype))
        self.register_buffer("col_indices", torch.as_tensor(np.asarray(cols)).to(index_dtype))
        self.register_buffer("values", values)
        self.register_buffer("rows", torch.as_tensor(np.asarray(rows, dtype=np.int64)))
        self.n_vertices = int(n_vertices)

    def _register_coo(self, matrix: torch.Tensor, rows: np.ndarray, n_vertices: int) -> None:
        """Register a (coalesced or not) COO matrix as the CSR buffers."""
        m = matrix.detach().cpu().coalesce()
        i, j = m.indices().numpy()
        indptr = np.zeros(m.shape[0] + 1, dtype=np.int64)
        np.cumsum(np.bincount(i, minlength=m.shape[0]), out=indptr[1:])
        self._register_csr(indptr, j, m.values(), rows, n_vertices)

    @property
    def shape(self) -> tuple[int, int]:
        """(R, V): rows built by number of vertices."""
        return (self.crow_indices.numel() - 1, self.n_vertices)

    @property
    def nnz(self) -> int:
        """Number of stored entries (diagonal included)."""
        return self.values.numel()

    def extra_repr(self) -> str:
        """``shape``, ``nnz``, the stored dtype and device (what ``print(op)`` shows)."""
        if "values" not in self._buffers:  # a subclass printed before it registered its buffers
            return ""
        return f"shape={self.shape}, nnz={self.nnz}, dtype={self.values.dtype}, device={self.values.device}"

    @property
    def spectrum_bounded(self) -> bool:
        """Whether e^{t L} cannot grow: safe to drive diffusions, energies and eigenbases.

        True for operators with a symmetric negative semi-definite stiffness (symmetric
        LocalizedLBO, cotan: subclasses say so) and for positive kernels: off-diagonal entries
        >= 0 and zero row sums put every eigenvalue in a Gershgorin disc of the closed left
        half-plane (eq. (14)). Consistent high-order operators (the local fit, moment
        corrections) have negative weights and are False: use them for pointwise quantities.
        """
        cached = getattr(self, "_bounded", None)
        if cached is None:
            vals = self.values.detach().double().cpu()
            off = self._row_of_entries().cpu() != self.col_indices.long().cpu()
            rows = self._row_of_entries().cpu()
            sums = torch.zeros(self.shape[0], dtype=torch.float64).index_add_(0, rows, vals)
            scale = vals.abs().max() if vals.numel() else torch.tensor(1.0)
            # row sums are zero up to the rounding of the stored dtype (float32 storage: ~1e-7 of a row)
            tol = 1e3 * torch.finfo(self.values.dtype).eps * float(scale)
            cached = bool((vals[off] >= 0).all()) and bool((sums.abs() <= tol).all())
            self._bounded = cached
        return cached

    @property
    def stable_time(self) -> float:
        """The largest explicit step h for which f + h L f cannot grow: 2 / max_x sum_y |L_xy|.

        Every eigenvalue of L lies in a Gershgorin disc, so |lambda| <= max_x sum_y |L_xy| = rho,
        and for a bounded spectrum (real lambda in [-rho, 0]: symmetric W, positive kernels)
        |1 + h lambda| <= 1 whenever h <= 2 / rho. For a graph Laplacian (cotan on the intrinsic
        Delaunay triangulation) rho = 2 max |L_xx|, so h = 1 / max |L_xx|.
        """
        cached = getattr(self, "_stable_time", None)
        if cached is None:
            rows = self._row_of_entries().cpu()
            sums = torch.zeros(self.shape[0], dtype=torch.float64).index_add_(
                0, rows, self.values.detach().double().cpu().abs()
            )
            rho = float(sums.max()) if sums.numel() else 0.0
            cached = 2.0 / rho if rho > 0 else float("inf")
            self._stable_time = cached
        return cached

    def check_bounded(self, consumer: str) -> None:
        """Raise a ValueError naming the fix when this operator could blow ``consumer`` up."""
        if not self.spectrum_bounded:
            raise ValueError(
                f"{consumer} needs an operator whose spectrum cannot grow, but this {type(self).__name__} has "
                "negative weights (a consistent pointwise operator: its eigenvalues can have positive real "
                "parts, e.g. at boundaries). Use torch_lbo.diffusion_operator(vertices, faces) (the intrinsic "
                "Delaunay Laplacian, symmetric, ~7 entries per row) for diffusions and energies, and "
                "torch_lbo.spectral.eigs(vertices, faces, k=k) for eigenbases"
            )

    @property
    def csr(self) -> torch.Tensor:
        """The operator as a sparse CSR tensor (R, V) sharing the buffers' memory."""
        return csr_tensor(self.crow_indices, self.col_indices, self.values, self.shape)

    def _row_of_entries(self) -> torch.Tensor:
        """(nnz,) int64 row of every stored entry."""
        crow = self.crow_indices.long()
        return torch.repeat_interleave(torch.arange(self.shape[0], device=crow.device), crow.diff())

    @property
    def matrix(self) -> torch.Tensor:
        """The operator as a coalesced sparse COO tensor (R, V), on the buffers' device and dtype.

        Built on each access (int64 indices: 16 bytes per entry more than the stored CSR); the
        values are shared with the ``values`` buffer.
        """
        index = torch.stack([self._row_of_entries(), self.col_indices.long()])
        return torch.sparse_coo_tensor(index, self.values, self.shape, is_coalesced=True, check_invariants=False)

    def _apply(self, fn, recurse=True):
        # .to()/.cuda()/.double() replace the buffers: cached casts of the old matrix are stale.
        self._cast = {}
        self._bounded = None
        return super()._apply(fn, recurse)

    def _pair_for(self, dtype: torch.dtype, device: torch.device) -> CSRPair:
        key = (dtype, device)
        pair = self._cast.get(key)
        if pair is None:
            # crow/col are shared with the buffers when already on the device; only values are
            # copied, and only for a cast
            crow = self.crow_indices.to(device)
            col = self.col_indices.to(device)
            pair = CSRPair(csr_tensor(crow, col, self.values.to(device=device, dtype=dtype), self.shape))
            self._cast[key] = pair
        return pair

    def _apply_2d(self, x: torch.Tensor) -> torch.Tensor:
        """(V, K) -> (R, K) in x's dtype and on x's device, differentiable in x."""
        if torch.compiler.is_compiling():
            return self._gather_apply(x)
        if x.dtype in HALF_DTYPES:
            return self._apply_2d(x.float()).to(x.dtype)
        return csr_matmul(self._pair_for(x.dtype, x.device), x)

    def compile_ready(self) -> SparseOperator:
        """Prepare the dense gather/index_add path that ``torch.compile`` uses (returns self).

        Sparse tensors are not supported inside compiled graphs; under ``torch.compile`` the
        operator is applied as ``zeros(R, K).index_add_(0, row, value * f[col])`` from index
        buffers made here (non-persistent, 8 + 8 + 8 bytes per entry; ``.to()`` moves them).
        """
        self.register_buffer("_coo_row", self._row_of_entries(), persistent=False)
        self.register_buffer("_coo_col", self.col_indices.long().clone(), persistent=False)
        self.register_buffer("_coo_val", self.values.detach().clone(), persistent=False)
        self._n_rows = int(self.shape[0])  # the sparse buffer itself must not be touched when compiled
        return self

    def _gather_apply(self, x: torch.Tensor) -> torch.Tensor:
        if not hasattr(self, "_coo_row"):
            raise RuntimeError("call `op.compile_ready()` before compiling a model that applies the operator")
        contrib = self._coo_val.to(x.dtype)[:, None] * x.index_select(0, self._coo_col)
        out = torch.zeros(self._n_rows, x.shape[1], dtype=x.dtype, device=x.device)
        return out.index_add(0, self._coo_row, contrib)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        """Apply the operator to vertex features.

        Parameters
        ----------
        f : tensor of shape (V,), (V, C) or (B, V, C), floating point (float16 and bfloat16 are
            applied in float32 and returned in their dtype)

        Returns
        -------
        tensor of the same shape with R in place of V, in f's dtype and on f's device;
        differentiable with respect to f. An empty batch (B = 0) or no channels (C = 0) gives an
        empty tensor of that shape, on every apply path (forward and backward).
        """
        if not isinstance(f, torch.Tensor):
            raise TypeError(f"`f` must be a torch.Tensor, got {type(f).__name__}")
        if not f.is_floating_point():
            raise TypeError(f"`f` must be floating point, got {f.dtype}: use `f.double()` or `f.float()`")
        n = self.n_vertices
        vdim = {1: 0, 2: 0, 3: 1}.get(f.dim())
        if vdim is None or f.shape[vdim] != n:
            raise ValueError(f"`f` should have shape (V,), (V,C) or (B,V,C) with V={n}, got {tuple(f.shape)}")
        if f.dim() == 1:
            return self._apply_2d(f.unsqueeze(1)).squeeze(1)
        if f.dim() == 2:
            return self._apply_2d(f)
        b, _, c = f.shape
        flat = f.permute(1, 0, 2).reshape(n, b * c)
        out = self._apply_2d(flat)
        # R from the product itself (not -1: an empty batch, b * c = 0, leaves -1 undetermined)
        return out.reshape(out.shape[0], b, c).permute(1, 0, 2)


class CSROperator(SparseOperator):
    """A SparseOperator from CSR arrays as they are (no method, no mass): e.g. one component of
    :class:`torch_lbo.TangentGradient`. ``values`` is stored in ``dtype``."""

    def __init__(
        self, indptr: np.ndarray, cols: np.ndarray, values: np.ndarray, n_vertices: int, dtype=torch.float64
    ) -> None:
        super().__init__()
        rows = np.arange(len(indptr) - 1, dtype=np.int64)
        self._register_csr(indptr, cols, torch.as_tensor(np.asarray(values)).to(dtype), rows, n_vertices)

    @property
    def spectrum_bounded(self) -> bool:
        """False: a first-order operator (a gradient component) has no spectrum to bound."""
        return False
