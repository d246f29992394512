"""A fast, differentiable apply path for a fixed sparse (R, V) operator on dense features.

``torch.sparse.mm`` on a COO matrix is slow in both directions, and a CSR matrix through plain
autograd is fast forward but slow backward: the gradient with respect to the features needs
``A.T @ grad``, and autograd forms ``A.T`` (a CSC view) and converts it to a multipliable layout
on every backward. :class:`CSRPair` builds ``A`` and ``A.T`` once, both as CSR, so that forward and
backward are the same kernel at the same cost. ``A.T`` is built on the first backward and cached:
an operator only ever applied without gradients never pays its memory.

Only the dense input is differentiable: the operator is a constant of the computation.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

__all__ = ["CSRPair", "csr_matmul", "csr_tensor", "index_dtype_for"]

# CSR crow indices hold offsets up to nnz, so int32 is exact below 2**31 stored entries.
_INT32_LIMIT = 2**31 - 1

# Value dtypes scipy's CSR->CSC conversion keeps as they are: it has no bfloat16, and it silently
# returns float16 data as float32.
_SCIPY_DTYPES = (torch.float32, torch.float64, torch.complex64, torch.complex128)


def index_dtype_for(nnz: int, n_rows: int, n_cols: int) -> torch.dtype:
    """int32 when every CSR index and offset fits, else int64."""
    # int32 halves the index traffic, and on CPU torch 2.13 (MKL) the int32 CSR @ dense kernel
    # runs about 2x faster than the int64 one for few columns; int64 only when offsets overflow.
    return torch.int32 if max(nnz, n_rows, n_cols) <= _INT32_LIMIT else torch.int64


def csr_tensor(crow: torch.Tensor, col: torch.Tensor, values: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """A sparse CSR tensor on valid arrays (sorted columns per row), without the invariant pass."""
    # The arrays come from a coalesced COO tensor or from a verified conversion, so the invariant
    # check (a full pass over the indices) would only cost time; opting out explicitly also
    # silences torch's warning about implicitly disabled checks.
    with warnings.catch_warnings():
        # torch's once-per-process "CSR support is in beta" notice says nothing actionable.
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return torch.sparse_csr_tensor(crow, col, values, shape, check_invariants=False)


def _transpose_csr(a: torch.Tensor) -> torch.Tensor:
    """CSR arrays of ``a.T`` from a CSR tensor ``a``, in ``a``'s index dtype.

    Parameters
    ----------
    a : sparse CSR tensor of shape (R, V)

    Returns
    -------
    sparse CSR tensor of shape (V, R), same value dtype, index dtype and device as ``a``.
    """
    n_rows, n_cols = a.shape
    if a.device.type == "cpu" and a.dtype in _SCIPY_DTYPES:
        # scipy's csr_tocsc is a single O(nnz + V) counting pass that allocates only its output:
        # on a 100k x 100k matrix with 10M entries (float32, one thread) it took 0.06 s with
        # 0.08 GB peak (plus ~0.25 s once per process to import scipy.sparse), against
        # 0.5 s / 0.26 GB for a stable torch argsort of the columns, 1.1 s / 0.48 GB for torch's
        # to_sparse_csc() and 1.5 s / 0.64 GB for coo.t().coalesce().to_sparse_csr().
        import scipy.sparse as sp

        index_dtype = a.crow_indices().dtype
        m = sp.csr_matrix(
            (a.values().numpy(), a.col_indices().numpy(), a.crow_indices().numpy()),
            shape=(n_rows, n_cols),
            copy=False,
        )
        t = m.tocsc()
        # scipy picks its own index dtype from nnz and the shape; keep ours so that A and A.T
        # run the same kernel.
        crow = torch.from_numpy(np.ascontiguousarray(t.indptr)).to(index_dtype)
        col = torch.from_numpy(np.ascontiguousarray(t.indices)).to(index_dtype)
        return csr_tensor(crow, col, torch.from_numpy(t.data), (n_cols, n_rows))
    # CUDA (no host round trip) or dtypes numpy lacks: torch's own conversion. The CSC arrays of A
    # are, read the other way, the CSR arrays of A.T.
    c = a.to_sparse_csc()
    return csr_tensor(c.ccol_indices(), c.row_indices(), c.values(), (n_cols, n_rows))


class CSRPair:
    """A sparse operator and its transpose, both as CSR, for :func:`csr_matmul`.

    Parameters
    ----------
    A : sparse CSR tensor of shape (R, V)
        The operator. Index dtype int32 when nnz < 2**31, else int64.
    AT : sparse CSR tensor of shape (V, R), optional
        Its transpose, same value dtype, index dtype and device as ``A``; built from ``A`` on the
        first access when not given (the first backward through :func:`csr_matmul`).

    Notes
    -----
    Once ``AT`` exists the pair holds the operator twice (for float32 values and int32 indices,
    16 bytes per stored entry instead of 8) in exchange for a backward as fast as the forward.
    """

    def __init__(self, A: torch.Tensor, AT: torch.Tensor | None = None) -> None:
        for name, t in (("A", A), ("AT", AT)):
            if t is not None and (not isinstance(t, torch.Tensor) or t.layout != torch.sparse_csr):
                raise TypeError(f"CSRPair.{name} must be a sparse CSR tensor")
        if AT is not None:
            if tuple(AT.shape) != tuple(A.shape)[::-1]:
                raise ValueError(f"AT has shape {tuple(AT.shape)}, expected {tuple(A.shape)[::-1]}")
            if A.dtype != AT.dtype or A.device != AT.device:
                raise ValueError("A and AT must have the same dtype and device")
        self.A = A
        self._AT = AT
        self._T: CSRPair | None = None

    def __repr__(self) -> str:
        built = "built" if self._AT is not None else "not built yet"
        return (
            f"CSRPair(shape={self.shape}, nnz={self.nnz}, dtype={self.dtype}, device={self.device}, "
            f"index dtype={self.A.crow_indices().dtype}, transpose {built})"
        )

    @property
    def AT(self) -> torch.Tensor:
        """The transpose, built on first access and kept."""
        if self._AT is None:
            self._AT = _transpose_csr(self.A)
        return self._AT

    @property
    def T(self) -> CSRPair:
        """The transposed pair (``AT``, ``A``), sharing both tensors."""
        if self._T is None:
            self._T = CSRPair(self.AT, self.A)
            self._T._T = self
        return self._T

    @classmethod
    def from_coo(cls, coo: torch.Tensor) -> CSRPair:
        """Build the pair from a 2-D sparse COO tensor.

        Parameters
        ----------
        coo : sparse COO tensor of shape (R, V), floating point (float32 or float64 typically)
            Coalesced is expected; an uncoalesced tensor is coalesced first (duplicates summed).

        Returns
        -------
        CSRPair
            On ``coo``'s device with ``coo``'s value dtype.
        """
        if not isinstance(coo, torch.Tensor) or coo.layout != torch.sparse_coo:
            raise TypeError("`coo` must be a sparse COO tensor")
        if coo.sparse_dim() != 2 or coo.dense_dim() != 0:
            raise ValueError(
                f"`coo` must be a 2-D sparse matrix without dense dimensions, got shape {tuple(coo.shape)}"
            )
        if not coo.is_coalesced():
            coo = coo.coalesce()
        n_rows, n_cols = coo.shape
        index_dtype = index_dtype_for(coo._nnz(), n_rows, n_cols)
        with warnings.catch_warnings():
            # torch's once-per-process "CSR support is in beta" notice says nothing actionable.
            warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
            a = coo.detach().to_sparse_csr()
        a = csr_tensor(a.crow_indices().to(index_dtype), a.col_indices().to(index_dtype), a.values(), (n_rows, n_cols))
        return cls(a)

    @property
    def shape(self) -> tuple[int, int]:
        """(R, V) of the operator ``A``."""
        return tuple(self.A.shape)  # type: ignore[return-value]

    @property
    def dtype(self) -> torch.dtype:
        """Value dtype of both matrices."""
        return self.A.dtype

    @property
    def device(self) -> torch.device:
        """Device of both matrices."""
        return self.A.device

    @property
    def nnz(self) -> int:
        """Number of stored entries of ``A`` (and of ``AT``)."""
        return int(self.A._nnz())

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> CSRPair:
        """A new pair on ``device`` with value dtype ``dtype`` (``None`` keeps the current one).

        Parameters
        ----------
        device : torch.device or str, optional
        dtype : torch.dtype, optional
            Floating point value dtype; the index dtype is kept.

        Returns
        -------
        CSRPair
            ``self`` itself when nothing changes, since the tensors are never modified in place.
        """
        device = self.device if device is None else torch.device(device)
        dtype = self.dtype if dtype is None else dtype
        if device == self.device and dtype == self.dtype:
            return self
        # An existing AT is moved rather than rebuilt: a copy is far cheaper than a transpose, and
        # moving keeps the int32 indices (to() never changes the index dtype).
        at = None if self._AT is None else self._AT.to(device=device, dtype=dtype)
        return CSRPair(self.A.to(device=device, dtype=dtype), at)


class _CSRMatmul(torch.autograd.Function):
    """``A @ x`` with ``A`` sparse CSR (R, V) and ``x`` dense (V, K); gradient for ``x`` only.

    The backward is again this Function, with the transposed pair, so that under
    ``create_graph=True`` the backward is itself differentiable (the op is linear in ``x``: the
    second derivative is the same product once more) and double backward comes for free.
    """

    @staticmethod
    def forward(ctx, pair: CSRPair, x: torch.Tensor) -> torch.Tensor:
        # Kept as an attribute: the operator is a constant, not a graph input, and
        # save_for_backward's version tracking has nothing to protect (nobody edits it in place).
        ctx.pair = pair
        A = pair.A
        if x.shape[1] == 0:
            # no columns (an empty batch or no channels): nothing to multiply, and cuSPARSE is not
            # asked for a zero-width product
            return x.new_zeros((A.shape[0], 0))
        if x.shape[1] == 1:
            # On CPU torch 2.13 (MKL) the matrix-vector kernel is ~2.5x faster than mm with one
            # column (8 ms against 21 ms on 100k rows x 10M entries, float32, one thread).
            return torch.mv(A, x[:, 0]).unsqueeze(1)
        return torch.mm(A, x)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        grad_x = None
        if ctx.needs_input_grad[1] and grad_out.shape[1] == 0:
            # nothing to multiply: the transpose is not built for an empty gradient
            grad_x = grad_out.new_zeros((ctx.pair.shape[1], 0))
        elif ctx.needs_input_grad[1]:
            # Incoming gradients can be expanded (stride 0, from sum()) or transposed; the kernel
            # was measured up to ~20% slower on column-major input with K=128, and a row-major copy
            # of the dense (R, K) gradient costs less than that (a no-op when already contiguous).
            grad_x = _CSRMatmul.apply(ctx.pair.T, grad_out.contiguous())
        return None, grad_x


def csr_matmul(pair: CSRPair, x: torch.Tensor) -> torch.Tensor:
    """Apply ``pair.A`` to dense features, differentiably in ``x``.

    Parameters
    ----------
    pair : CSRPair
        Operator of shape (R, V).
    x : tensor of shape (V, K) or (V,)
        Same dtype and device as ``pair`` (see :meth:`CSRPair.to`).

    Returns
    -------
    tensor of shape (R, K), or (R,) for 1-D ``x``, in ``x``'s dtype and on its device
    (K = 0 gives an empty (R, 0) tensor, on every device, forward and backward). The backward to ``x`` costs one product with ``pair.AT``, about the cost of the forward.
    No gradient flows to the operator's values.
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"`x` must be a torch.Tensor, got {type(x).__name__}")
    if x.layout != torch.strided:
        raise TypeError("`x` must be a dense (strided) tensor")
    if x.dim() not in (1, 2):
        raise ValueError(f"`x` must have shape (V,) or (V, K), got {tuple(x.shape)}")
    n_cols = pair.shape[1]
    if x.shape[0] != n_cols:
        raise ValueError(f"`x` has {x.shape[0]} rows, the operator has {n_cols} columns")
    if x.dtype != pair.dtype or x.device != pair.device:
        # torch.mm would refuse too, but with a message that names neither the pair nor the fix.
        raise ValueError(
            f"`x` is {x.dtype} on {x.device} but the operator is {pair.dtype} on {pair.device}; "
            "use pair.to(device=..., dtype=...)"
        )
    if x.dim() == 1:
        return _CSRMatmul.apply(pair, x.unsqueeze(1)).squeeze(1)
    return _CSRMatmul.apply(pair, x)
