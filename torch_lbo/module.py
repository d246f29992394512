"""The public operator: :class:`LocalizedLBO`, a ``torch.nn.Module``, and :func:`localized_lbo`."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .correction import CORRECTIONS
from .geodesics import BACKENDS, truncated_distances
from .geometry import boundary_vertices, one_ring_areas
from .memory import check_build_memory, estimate_entries
from .mesh_checks import check_manifold_edges, check_mesh, check_rows
from .operator import assemble, corrected_assemble, resolve_parameters, symmetric_assemble
from .sparse_apply import CSRPair, csr_matmul, csr_tensor, index_dtype_for

__all__ = ["LocalizedLBO", "SparseOperator", "localized_lbo"]

log = logging.getLogger(__name__)


class SparseOperator(torch.nn.Module):
    """A fixed sparse (R, V) operator on vertex functions, applied as ``op(f)``.

    Stored as three CSR buffers (``.to()`` and ``state_dict`` carry them): ``crow_indices``
    (R+1,), ``col_indices`` (nnz,) and ``values`` (nnz,), the indices int32 while nnz < 2**31
    (else int64). At rest that is 4 + 8 = 12 bytes per entry in float64, 8 in float32.
    ``op.matrix`` (COO) and ``op.csr`` are built from them on demand. Shared by
    :class:`LocalizedLBO` and the baselines, so that every operator of the library is called the
    same way.
    """

    crow_indices: torch.Tensor
    col_indices: torch.Tensor
    values: torch.Tensor
    rows: torch.Tensor
    n_vertices: int

    def __init__(self) -> None:
        super().__init__()
        self._cast: dict[tuple[torch.dtype, torch.device], CSRPair | torch.Tensor] = {}

    def _register_csr(self, indptr: np.ndarray, cols: np.ndarray, values: torch.Tensor, rows: np.ndarray,
                      n_vertices: int) -> None:
        """Register the CSR buffers; ``cols`` sorted within each row, ``values`` already in the stored dtype."""
        index_dtype = index_dtype_for(len(cols), len(indptr) - 1, n_vertices)
        self.register_buffer("crow_indices", torch.from_numpy(np.asarray(indptr)).to(index_dtype))
        self.register_buffer("col_indices", torch.from_numpy(np.asarray(cols)).to(index_dtype))
        self.register_buffer("values", values)
        self.register_buffer("rows", torch.from_numpy(np.asarray(rows, dtype=np.int64)))
        self.n_vertices = n_vertices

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

    @property
    def csr(self) -> torch.Tensor:
        """The operator as a sparse CSR tensor (R, V) sharing the buffers' memory."""
        return csr_tensor(self.crow_indices, self.col_indices, self.values, self.shape)

    @property
    def matrix(self) -> torch.Tensor:
        """The operator as a coalesced sparse COO tensor (R, V), on the buffers' device and dtype.

        Built on each access (int64 indices: 16 bytes per entry more than the stored CSR); the
        values are shared with the ``values`` buffer.
        """
        crow = self.crow_indices.long()
        row = torch.repeat_interleave(torch.arange(self.shape[0], device=crow.device), crow.diff())
        index = torch.stack([row, self.col_indices.long()])
        return torch.sparse_coo_tensor(index, self.values, self.shape, is_coalesced=True, check_invariants=False)

    def _apply(self, fn, recurse=True):
        # .to()/.cuda()/.double() replace the buffers: cached casts of the old matrix are stale.
        self._cast = {}
        return super()._apply(fn, recurse)

    def _apply_2d(self, x: torch.Tensor) -> torch.Tensor:
        """(V, K) -> (R, K) in x's dtype and on x's device, differentiable in x.

        On the CPU through the CSR buffers and, for the backward, their transpose (built on the
        first backward and cached): forward and backward are the same kernel, ~10-40x faster than
        COO ``torch.sparse.mm`` (see docs/performance.md). Elsewhere through COO
        ``torch.sparse.mm``. Casts are made once per (dtype, device) and cached until the module
        is moved.
        """
        if torch.compiler.is_compiling():
            return self._gather_apply(x)
        key = (x.dtype, x.device)
        cached = self._cast.get(key)
        if cached is None:
            if x.device.type == "cpu":
                # crow/col are shared with the buffers; only values are copied, and only for a cast
                values = self.values.to(device=x.device, dtype=x.dtype)
                cached = CSRPair(csr_tensor(self.crow_indices.cpu(), self.col_indices.cpu(), values, self.shape))
            else:
                cached = self.matrix.to(device=x.device, dtype=x.dtype)
            self._cast[key] = cached
        if isinstance(cached, CSRPair):
            return csr_matmul(cached, x)
        return torch.sparse.mm(cached, x)

    def compile_ready(self) -> SparseOperator:
        """Prepare the dense gather/index_add path that ``torch.compile`` uses (returns self).

        Sparse tensors are not supported inside compiled graphs; under ``torch.compile`` the
        operator is applied as ``zeros(R, K).index_add_(0, row, value * f[col])`` from index
        buffers made here (non-persistent, 8 + 8 + 8 bytes per entry; ``.to()`` moves them).
        """
        m = self.matrix.coalesce()
        self.register_buffer("_coo_row", m.indices()[0].clone(), persistent=False)
        self.register_buffer("_coo_col", m.indices()[1].clone(), persistent=False)
        self.register_buffer("_coo_val", m.values().clone(), persistent=False)
        self._n_rows = int(m.shape[0])  # the sparse buffer itself must not be touched when compiled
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
        f : tensor of shape (V,), (V, C) or (B, V, C), floating point

        Returns
        -------
        tensor of the same shape with R in place of V, in f's dtype and on f's device;
        differentiable with respect to f.
        """
        if not isinstance(f, torch.Tensor):
            raise TypeError(f"`f` must be a torch.Tensor, got {type(f).__name__}")
        if not f.is_floating_point():
            raise TypeError(f"`f` must be floating point, got {f.dtype}: use `f.double()` or `f.float()`")
        n = self.n_vertices
        vdim = {1: 0, 2: 0, 3: 1}.get(f.dim())
        if vdim is None or f.shape[vdim] != n:
            raise ValueError(
                f"`f` should have shape (V,), (V,C) or (B,V,C) with V={n}, got {tuple(f.shape)}"
            )
        if f.dim() == 1:
            return self._apply_2d(f.unsqueeze(1)).squeeze(1)
        if f.dim() == 2:
            return self._apply_2d(f)
        b, _, c = f.shape
        flat = f.permute(1, 0, 2).reshape(n, b * c)
        out = self._apply_2d(flat)
        return out.reshape(-1, b, c).permute(1, 0, 2)


class LocalizedLBO(SparseOperator):
    r"""Localized discrete Laplace-Beltrami operator of Li, Xu & Zhang (2015), eq. (14).

    For every row vertex x, over the vertices p of its geodesic ball d(p, x) <= r_x,

    .. math::
        (L f)(x) = \frac{1}{4\pi t_x^2} \sum_{p} \frac{A(p)}{3}
                   e^{-d(p,x)^2 / (4 t_x)} \, (f(p) - f(x)),

    with A(p) the area of p's one-ring. L approximates :math:`\Delta = \mathrm{div}\,\nabla`
    (negative semi-definite, so that :math:`\Delta \mathbf{x} = 2\mathbf{H}`, the mean curvature
    normal) and converges pointwise as the mesh is refined. The operator is built once, in
    float64, at construction; calling the module applies it.

    Parameters
    ----------
    vertices : (V, 3) float tensor or array
    faces : (F, 3) integer tensor or array
        Counter-clockwise seen from outside for outward normals (only the sign of
        :func:`torch_lbo.mean_curvature` depends on it).
    preset : {"unstructured", "regular"}
        The law t_x = beta d_x^gamma of Section 5, d_x the mean length of the edges at x:
        ``"unstructured"`` (beta, gamma) = (0.0568, 0.9215), eq. (21), converges on general
        meshes and is the default; ``"regular"`` (0.2601, 1.7947), eq. (20), has t ~ d^1.8 and
        converges only on true three-directional lattices (see docs/operator.md).
    beta, gamma : float, optional
        A law of your own instead of the preset (both or neither).
    t : float or (V,) array, optional
        Kernel times in mesh units squared, instead of any law.
    r : float or (V,) array, optional
        Truncation radii in mesh units, instead of eq. (22).
    eta : float
        Truncation error threshold of eq. (22).
    scale : "auto" or float
        The length unit in which the presets (and eq. (22)) are applied,
        t = scale^2 beta (d/scale)^gamma. ``1.0`` is the paper's convention (its tables use it).
        ``"auto"`` uses sqrt(area / 4 pi) (:func:`torch_lbo.operator.reference_length`), so that
        scaling the mesh by s scales L by exactly 1/s^2 and Lx by 1/s.
    geodesic : {"exact", "heat", "euclidean"}
        How d(p, x) is computed (:mod:`torch_lbo.geodesics`). ``"exact"`` polyhedral geodesics
        are the default and the only backend with which the operator converges.
    rows : (R,) integer array, optional
        Build only these rows: the operator is (R, V) and costs only those rows' work.
    dtype : torch.dtype
        dtype of the stored matrix (the build itself is always float64).
    progress : bool, optional
        tqdm progress bar; by default shown for builds of 2,000 rows or more.
    correction : {None, "quadratic", "quartic"}
        Moment-corrected weights (docs/beyond.md): each row's weights are changed minimally so
        that it is exact on the monomials of degree 1-2 (or 1-4) in tangent coordinates, with a
        per-row fallback (``op.correction_level``: 0 as asked, 1 quadratic, 2 uncorrected). It
        changes the defaults to half the law's t and r = 6 sqrt(t) (explicit ``t``/``r`` win).
    max_memory : float, optional
        Bytes the build may use at its peak (default: 80% of the memory available). The entries
        are estimated from a sample of rows before any geodesic work; a build that would not fit
        raises :class:`torch_lbo.memory.OperatorTooLarge` (a ``MemoryError``) naming the knobs.
    symmetric : bool
        Build the symmetrizable variant L = M^-1 W (one time t_xp = sqrt(t_x t_p) per pair, the
        union of the balls): W (sparse, symmetric) and M ((V,) lumped mass) become buffers and
        :func:`torch_lbo.spectral.eigs` solves W psi = -lambda M psi. Needs every row.
    workers : int, optional
        Processes for the geodesics (default: every core this process may use; builds of fewer
        than 400 rows run in this process). The operator is bitwise identical for any value.

    Attributes
    ----------
    crow_indices, col_indices, values : tensors, the operator in CSR layout (buffers: ``.to()`` and
        ``state_dict`` carry them); indices int32 below 2**31 entries, values in ``dtype``:
        12 bytes per entry at rest in float64, 8 in float32 (see docs/performance.md)
    matrix : torch sparse COO tensor, shape (V, V) or (R, V), coalesced, built from the buffers on
        each access; ``csr`` the same as a CSR tensor sharing the buffers' memory
    t : (V,) float64 tensor, kernel time of every vertex
    r : (R,) float64 tensor, truncation radius of every built row
    rows : (R,) int64 tensor, the built rows (``arange(V)`` without ``rows=``)
    mass : (V,) tensor, the lumped mass A(p)/3 (the M of <f, g>_M = sum_p M_p f(p) g(p))
    reaches_boundary : (R,) bool tensor, rows whose ball contains a boundary vertex; there the
        kernel is cut off on one side and the operator is biased (see docs/robustness.md)
    scale : float, the length unit the presets were applied in
    build_seconds : float, wall time of the build

    Examples
    --------
    >>> import trimesh, torch
    >>> from torch_lbo import LocalizedLBO
    >>> m = trimesh.creation.icosphere(subdivisions=3)
    >>> op = LocalizedLBO(m.vertices, m.faces)
    >>> Lx = op(torch.as_tensor(m.vertices))            # (V, 3), about -2 x on the unit sphere
    """

    matrix: torch.Tensor
    t: torch.Tensor
    r: torch.Tensor
    rows: torch.Tensor

    def __init__(
        self,
        vertices: Any,
        faces: Any,
        *,
        preset: str = "unstructured",
        beta: float | None = None,
        gamma: float | None = None,
        t: Any = None,
        r: Any = None,
        eta: float = 1e-4,
        scale: Any = "auto",
        geodesic: str = "exact",
        rows: Any = None,
        dtype: torch.dtype = torch.float64,
        progress: bool | None = None,
        workers: int | None = None,
        symmetric: bool = False,
        correction: str | None = None,
        max_memory: float | None = None,
    ) -> None:
        super().__init__()
        start = time.perf_counter()
        v, f = check_mesh(vertices, faces)
        n = v.shape[0]
        if geodesic not in BACKENDS:
            raise ValueError(f"`geodesic` must be one of {BACKENDS}, got {geodesic!r}")
        if geodesic == "exact":
            check_manifold_edges(f)
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise TypeError(f"`dtype` must be a floating torch.dtype, got {dtype!r}")
        row_idx = check_rows(rows, n)
        if symmetric and row_idx is not None:
            raise ValueError("`symmetric=True` needs every row (the union of the balls): do not pass `rows`")
        if correction is not None:
            if correction not in CORRECTIONS:
                raise ValueError(f"`correction` must be None or one of {CORRECTIONS}, got {correction!r}")
            if symmetric:
                raise ValueError("`correction` and `symmetric=True` do not combine: corrected weights are not symmetric")
        all_rows = row_idx is None
        if all_rows:
            row_idx = np.arange(n, dtype=np.int64)

        # The corrected operator's rule (docs/beyond.md): half the law's t, r = 6 sqrt(t).
        law_factor, radius_rule = (0.5, 6.0) if correction is not None else (1.0, None)
        params = resolve_parameters(
            v, f, row_idx, preset=preset, beta=beta, gamma=gamma, t=t, r=r, eta=eta, scale=scale,
            law_factor=law_factor, radius_in_sqrt_t=radius_rule,
        )
        variant = "symmetric" if symmetric else ("corrected" if correction is not None else "plain")
        check_build_memory(estimate_entries(v, row_idx, params.r, symmetric), max_memory, variant)
        # A float32 operator of eq. (14) keeps float32 distances: they become its values in place.
        plain32 = dtype == torch.float32 and not symmetric and correction is None
        balls = truncated_distances(v, f, row_idx, params.r, geodesic, progress=progress, workers=workers,
                                    distance_dtype=np.float32 if plain32 else np.float64)
        shape = (len(row_idx), n)
        self._ball_sizes = balls.sizes
        self.register_buffer("reaches_boundary", torch.from_numpy(_reaches_boundary(balls, f, n)))
        if symmetric:
            indptr, cols, w_vals, mass = symmetric_assemble(balls, params, v, f)
            del balls
            w_rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
            w_index = torch.stack([torch.from_numpy(w_rows), torch.from_numpy(cols.astype(np.int64))])
            w_matrix = torch.sparse_coo_tensor(w_index, torch.from_numpy(w_vals).to(dtype), shape,
                                               is_coalesced=True, check_invariants=False)
            self.register_buffer("W", w_matrix)
            self.register_buffer("M", torch.from_numpy(mass).to(dtype))
            vals = w_vals / mass[w_rows]
            del w_rows, w_index
        else:
            if correction is not None:
                vals, level = corrected_assemble(balls, params, v, f, correction)
                self.register_buffer("correction_level", torch.from_numpy(level))
            else:
                # in place: the distances become the values, no second 8 bytes per entry
                vals = assemble(balls, params, v, f, overwrite=True)
            indptr, cols = balls.indptr, balls.indices
            del balls
        self._register_csr(indptr, cols, torch.from_numpy(vals).to(dtype), row_idx, n)
        del vals, cols
        self.symmetric = symmetric
        self.correction = correction
        self.register_buffer("t", torch.from_numpy(params.t))
        self.register_buffer("r", torch.from_numpy(params.r))
        # the lumped mass A(p)/3 of eq. (14), for inner products <f, g>_M (regularizers, spectra)
        self.register_buffer("mass", torch.from_numpy(one_ring_areas(v, f) / 3.0).to(dtype))
        self.scale = params.scale
        self.geodesic = geodesic
        self.preset = preset if (t is None and beta is None) else None
        self.all_rows = all_rows
        self.build_seconds = time.perf_counter() - start
        log.info(
            "LocalizedLBO: %d x %d, %d nonzeros (mean ball %.1f vertices), %s geodesics, %.2f s",
            shape[0], shape[1], self.nnz, self._ball_sizes.mean(), geodesic, self.build_seconds,
        )

    @property
    def ball_sizes(self) -> np.ndarray:
        """|V_r(x)| of every built row, the vertex itself included, shape (R,)."""
        return self._ball_sizes

    def save(self, path: str | Path) -> None:
        """Write the operator to ``path`` atomically (see :mod:`torch_lbo.persistence`)."""
        from .persistence import save_operator

        save_operator(self, path)

    @classmethod
    def load(cls, path: str | Path) -> LocalizedLBO:
        """Read an operator written by :meth:`save`; ``ValueError`` on a corrupt or foreign file."""
        from .persistence import load_operator

        return load_operator(cls, path)

    def extra_repr(self) -> str:
        r, v = self.shape
        law = f"preset={self.preset!r}" if self.preset else "custom t"
        extra = (", symmetric=True" if self.symmetric else "") + (
            f", correction={self.correction!r}" if self.correction else ""
        )
        return f"shape=({r}, {v}), nnz={self.nnz}, {law}, scale={self.scale:.4g}, geodesic={self.geodesic!r}{extra}"


def _reaches_boundary(balls, faces: np.ndarray, n: int) -> np.ndarray:
    """(R,) bool: rows whose ball contains a boundary vertex (its kernel is cut on one side)."""
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[boundary_vertices(faces)] = True
    if len(balls.indices) == 0:
        return np.zeros(len(balls.indptr) - 1, dtype=bool)
    # every ball holds at least its own vertex, so no row is empty and reduceat is exact
    return np.logical_or.reduceat(on_boundary[balls.indices], balls.indptr[:-1])


def localized_lbo(vertices: Any, faces: Any, **options: Any) -> torch.Tensor:
    """One call: the sparse COO operator of eq. (14), shape (V, V) or (R, V), coalesced.

    Takes the same keyword options as :class:`LocalizedLBO`; use the module to apply the operator
    repeatedly or inside a network.
    """
    return LocalizedLBO(vertices, faces, **options).matrix
