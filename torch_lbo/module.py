"""The public operator: :class:`LocalizedLBO`, a thin ``torch.nn.Module`` over a build, and :func:`localized_lbo`.

The work is :func:`torch_lbo.build.build_operator`'s; the module registers what it returns as
buffers (``.to()`` and ``state_dict`` carry them, with the plain attributes as extra state), so
that ``LocalizedLBO.from_state_dict(op.state_dict())`` and :meth:`LocalizedLBO.load` give the
same operator back without building anything.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from .build import BuiltOperator, build_operator
from .persistence import read_state, write_state
from .sparse_apply import csr_tensor
from .storage import SparseOperator

__all__ = ["LocalizedLBO", "SparseOperator", "diffusion_operator", "localized_lbo"]

#: The plain attributes of a built operator, carried as the module's extra state.
_ATTRIBUTES = ("scale", "geodesic", "preset", "symmetric", "correction", "order", "all_rows", "build_seconds")


class LocalizedLBO(SparseOperator):
    r"""A pointwise-convergent discrete Laplace-Beltrami operator on a triangle mesh, as a Module.

    Which operator (``correction=``, docs/operator.md):

    - ``"auto"`` (the default): the local polynomial fit ``"gmls"`` below, unless one of the
      heat-kernel options (``preset``, ``beta``/``gamma``, ``t``, ``r``, ``eta``, ``scale``,
      ``geodesic``, ``symmetric=True``) is given, in which case eq. (14);
    - ``"gmls"``: a generalised moving least squares fit (:mod:`torch_lbo.local_fit`) of order
      ``order`` (default 4) on the 28 nearest vertices *through the surface*, with a per-row
      a-posteriori choice of order (``op.correction_level``: 4, 6 on boundary rows, 2, 0 for the positive fallback).
      Fourth-order accurate on resolved surfaces, consistent up to the boundary, 28 entries per
      row, no geodesics. Its weights can be negative and it is not symmetric: it is the operator
      for *pointwise* quantities (curvature, features), not for diffusions or energies (those
      refuse it; use ``symmetric=True``, see :func:`torch_lbo.diffusion_operator`);
    - ``None``: the paper's eq. (14), exactly as before, with its parameter rules:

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
    vertices : (V, 3) float tensor or array, or a mesh (``trimesh.Trimesh``, :class:`LoadedMesh`,
        anything with ``.vertices`` and ``.faces``) with ``faces`` left out. Half-precision
        vertices are converted to float64 with a warning (their rounding is already done).
    faces : (F, 3) integer tensor or array
        Counter-clockwise seen from outside for outward normals (only the sign of
        :func:`torch_lbo.mean_curvature` depends on it).
    preset : {"unstructured", "regular"}
        (Heat-kernel operators only, like ``beta``, ``gamma``, ``t``, ``r``, ``eta``, ``scale``,
        ``geodesic`` and ``symmetric``; their defaults are "unstructured", 1e-4, "auto", "exact".)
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
        ``"auto"`` uses sqrt(area / 4 pi) (:func:`torch_lbo.parameters.reference_length`), so that
        scaling the mesh by s scales L by exactly 1/s^2 and Lx by 1/s.
    geodesic : {"windows", "exact", "dgpc", "heat", "euclidean"}
        How d(p, x) is computed (:mod:`torch_lbo.geodesics`). ``"exact"`` (the default: the
        paper's tables to every printed digit) and ``"windows"`` are exact polyhedral geodesics
        (pygeodesic's MMP on patches; compiled window propagation, the same Table 1 values and
        1.5-2.3x faster), ``"dgpc"`` near-exact and faster; with ``"heat"`` the operator does
        not converge (docs/geodesics.md).
    rows : (R,) integer array, optional
        Build only these rows: the operator is (R, V) and costs only those rows' work.
    dtype : torch.dtype
        dtype of the stored matrix (the build itself is always float64).
    progress : bool, optional
        tqdm progress bar; by default shown for builds of 2,000 rows or more.
    order : int
        Polynomial order of ``"gmls"`` (2..6; 4 by default).
    correction : {"auto", "gmls", None, "quadratic", "quartic"}
        The operator (see above). ``"quadratic"``/``"quartic"``: eq. (14) with
        moment-corrected weights (docs/beyond.md): each row's weights are changed minimally so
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
    W, M : with ``symmetric=True``, the symmetric stiffness W (sparse CSR, the pattern of the
        operator, values in the ``W_values`` buffer) and M = ``mass``, so that L = M^-1 W
    ball_sizes : (R,) int64 array, |V_r(x)| of every built row (the ``ball_size`` buffer)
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

    t: torch.Tensor
    r: torch.Tensor
    rows: torch.Tensor

    def __init__(
        self,
        vertices: Any,
        faces: Any = None,
        *,
        preset: str | None = None,
        beta: float | None = None,
        gamma: float | None = None,
        t: Any = None,
        r: Any = None,
        eta: float | None = None,
        scale: Any = None,
        geodesic: str | None = None,
        rows: Any = None,
        dtype: torch.dtype = torch.float64,
        progress: bool | None = None,
        workers: int | None = None,
        symmetric: bool = False,
        correction: str | None = "auto",
        order: int = 4,
        max_memory: float | None = None,
    ) -> None:
        super().__init__()
        built = build_operator(
            vertices,
            faces,
            preset=preset,
            beta=beta,
            gamma=gamma,
            t=t,
            r=r,
            eta=eta,
            scale=scale,
            geodesic=geodesic,
            rows=rows,
            dtype=dtype,
            progress=progress,
            workers=workers,
            symmetric=symmetric,
            correction=correction,
            order=order,
            max_memory=max_memory,
        )
        self._adopt(built)

    def _adopt(self, built: BuiltOperator) -> None:
        """Register a build's arrays as buffers and its attributes as plain attributes."""
        dtype = built.values.dtype
        self._register_csr(built.indptr, built.indices, built.values, built.rows, built.n_vertices)
        self.register_buffer("t", None if built.t is None else torch.as_tensor(built.t))
        self.register_buffer("r", torch.as_tensor(built.r))
        # the lumped mass A(p)/3 of eq. (14), for inner products <f, g>_M (regularizers, spectra)
        self.register_buffer("mass", torch.as_tensor(built.mass).to(dtype))
        self.register_buffer("ball_size", torch.as_tensor(np.asarray(built.ball_sizes, dtype=np.int64)))
        self.register_buffer("reaches_boundary", torch.as_tensor(built.reaches_boundary))
        if built.stiffness is not None:
            self.register_buffer("W_values", built.stiffness)
        if built.correction_level is not None:
            self.register_buffer("correction_level", torch.as_tensor(built.correction_level))
        self.set_extra_state(built.attributes)

    def get_extra_state(self) -> dict[str, Any]:
        """The plain attributes (scale, geodesic, preset, ...) that ``state_dict`` carries."""
        return {"n_vertices": self.n_vertices, **{k: getattr(self, k) for k in _ATTRIBUTES}}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        for k in _ATTRIBUTES:
            setattr(self, k, state.get(k))  # files of format 2 have no `order`
        if "n_vertices" in state:
            self.n_vertices = int(state["n_vertices"])

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> LocalizedLBO:
        """The operator whose ``state_dict()`` is ``state``, without building anything."""
        op = cls.__new__(cls)
        SparseOperator.__init__(op)
        extra = state.get("_extra_state")
        if not isinstance(extra, dict) or "crow_indices" not in state:
            raise ValueError("`state` is not the state_dict of a LocalizedLBO (no CSR buffers or attributes)")
        for name, value in state.items():
            if name != "_extra_state":
                op.register_buffer(name, value)
        op.set_extra_state(extra)
        return op

    @property
    def spectrum_bounded(self) -> bool:
        """Symmetric W is negative semi-definite; otherwise decided from the values (SparseOperator)."""
        return True if self.symmetric else super().spectrum_bounded

    @property
    def ball_sizes(self) -> np.ndarray:
        """|V_r(x)| of every built row, the vertex itself included, shape (R,)."""
        return self.ball_size.cpu().numpy()

    @property
    def W(self) -> torch.Tensor:
        """The symmetric stiffness W of ``symmetric=True`` as a sparse CSR tensor (V, V); L = M^-1 W."""
        if not self.symmetric:
            raise AttributeError("`W` exists for symmetric operators only: build with symmetric=True")
        return csr_tensor(self.crow_indices, self.col_indices, self.W_values, self.shape)

    @property
    def M(self) -> torch.Tensor:
        """The lumped mass as the diagonal of M in L = M^-1 W, shape (V,) (the ``mass`` buffer)."""
        return self.mass

    def save(self, path: str | Path) -> None:
        """Write the operator to ``path`` atomically (see :mod:`torch_lbo.persistence`)."""
        write_state(self.state_dict(), path)

    @classmethod
    def load(cls, path: str | Path) -> LocalizedLBO:
        """Read an operator written by :meth:`save`; ``ValueError`` on a corrupt or foreign file."""
        return cls.from_state_dict(read_state(path))

    def extra_repr(self) -> str:
        r, v = self.shape
        if self.correction == "gmls":
            return f"shape=({r}, {v}), nnz={self.nnz}, correction='gmls', order={self.order}"
        law = f"preset={self.preset!r}" if self.preset else "custom t"
        extra = (", symmetric=True" if self.symmetric else "") + (
            f", correction={self.correction!r}" if self.correction else ""
        )
        return f"shape=({r}, {v}), nnz={self.nnz}, {law}, scale={self.scale:.4g}, geodesic={self.geodesic!r}{extra}"


def localized_lbo(vertices: Any, faces: Any = None, **options: Any) -> torch.Tensor:
    """One call: the sparse COO operator, shape (V, V) or (R, V), coalesced.

    Takes the same keyword options as :class:`LocalizedLBO` (and builds no module); use the
    module to apply the operator repeatedly or inside a network.
    """
    built = build_operator(vertices, faces, **options)
    row = np.repeat(np.arange(len(built.rows), dtype=np.int64), np.diff(built.indptr))
    index = torch.stack([torch.from_numpy(row), torch.from_numpy(built.indices.astype(np.int64))])
    shape = (len(built.rows), built.n_vertices)
    return torch.sparse_coo_tensor(index, built.values, shape, is_coalesced=True, check_invariants=False)


def diffusion_operator(vertices: Any, faces: Any = None, **options: Any) -> LocalizedLBO:
    """The operator for diffusions, energies and eigenbases: eq. (14), symmetric (L = M^-1 W).

    Its spectrum cannot grow (W symmetric negative semi-definite, M positive), on closed and open
    meshes alike, which the consistent default operator does not promise. Distances are chord
    lengths restricted to the surface by default (``geodesic="euclidean"``: eq. (14) with them
    converges, and a diffusion does not need geodesic accuracy); every option of
    :class:`LocalizedLBO` may be given.
    """
    options = {"geodesic": "euclidean", **options, "symmetric": True, "correction": None}
    return LocalizedLBO(vertices, faces, **options)
