"""The public operator: :class:`LocalizedLBO`, a thin ``torch.nn.Module`` over a build, and :func:`localized_lbo`.

The work is :func:`torch_lbo.build.build_operator`'s; the module registers what it returns as
buffers (``.to()`` and ``state_dict`` carry them, with the plain attributes as extra state), so
that ``LocalizedLBO.from_state_dict(op.state_dict())`` and :meth:`LocalizedLBO.load` give the
same operator back without building anything.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .build import ATTRIBUTES, BuiltOperator, build_operator
from .mesh.checks import as_numpy, check_mesh, mesh_arrays
from .methods import (
    DEFAULT_DIFFUSION_METHOD,
    METHODS,
    BuildOptions,
    correction_of,
    level_from_row_order,
    row_order_from_level,
    upgrade_attributes,
)
from .storage.operator import CSROperator, SparseOperator
from .storage.persistence import read_state, write_state
from .storage.sparse_apply import csr_tensor

__all__ = [
    "LocalizedLBO",
    "SparseOperator",
    "TangentGradient",
    "diffusion_operator",
    "localized_lbo",
    "tangent_gradient",
]


class LocalizedLBO(SparseOperator):
    r"""A pointwise-convergent discrete Laplace-Beltrami operator on a triangle mesh, as a Module.

    Which operator: ``method=``, a name of :data:`torch_lbo.METHODS` (docs/operator.md):

    - ``"fit"`` (the default): a generalised moving least squares fit (:mod:`torch_lbo.fit`) of
      order ``order`` (default 4) on the 28 nearest vertices *through the surface*, with a per-row
      a-posteriori choice of order (``op.row_order``: 4, 6 on boundary rows, 2, 0 for the positive
      fallback). Fourth-order accurate on resolved surfaces, consistent up to the boundary, 28
      entries per row, no geodesics. Its weights can be negative and it is not symmetric: it is
      the operator for *pointwise* quantities (curvature, features), not for diffusions or
      energies (those refuse it; see :func:`torch_lbo.diffusion_operator`). Non-manifold edges
      (3 or more triangles) are accepted with a warning naming the first: a row at one of their
      vertices fits one surface through every sheet that meets there, so its value is no sheet's
      Laplacian; the other rows see their own sheet (the stencil drops vertices whose normal does
      not agree with the row's);
    - ``"eq14"``: the paper's eq. (14), exactly as the paper has it, with its parameter rules;
      ``"eq14-symmetric"`` its symmetrizable variant (diffusions, spectra); ``"eq14-quadratic"``
      and ``"eq14-quartic"`` with moment-corrected weights. With the default exact geodesics they
      refuse non-manifold edges (a ``ValueError`` naming the first); the other ``geodesic``
      backends accept them (the windows propagate onto every sheet at such an edge);
    - ``"intrinsic-delaunay"``: the compact diffusion operator, see :func:`torch_lbo.diffusion_operator`.

    Eq. (14): for every row vertex x, over the vertices p of its geodesic ball d(p, x) <= r_x,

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
    method : str
        The operator, a name of :data:`torch_lbo.METHODS` (see above); ``"fit"`` by default.
    preset : {"unstructured", "regular"}
        (Heat-kernel methods only, like ``beta``, ``gamma``, ``t``, ``r``, ``eta``, ``scale`` and
        ``geodesic``; their defaults are "unstructured", 1e-4, "auto", "exact".)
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
        ``"auto"`` uses sqrt(area / 4 pi) (:func:`torch_lbo.eq14.parameters.reference_length`), so that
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
        tqdm progress bar; by default (None) shown for builds of 2,000 rows or more once they have
        run for a second (a shorter build shows none).
    order : int
        Polynomial order of ``"fit"`` (2..6; 4 by default).
    referee : bool, optional
        ``"fit"`` only (default on): on coarse rows (stencil radius x |H| > 0.07,
        ``fit.referee.REFEREE_RESOLUTION``) an order-6 fit referees between the fit's and the
        intrinsic Delaunay row's value on the surface's own height, and the row takes the closer
        one as one more exactness condition (it stays exact on the polynomials of degree <= 5);
        ``op.row_fallback`` flags those rows (:mod:`torch_lbo.fit.referee`). False builds the
        plain fit.
    min_radius : float, optional
        ``"fit"`` only: a length in the mesh's units below which no row is fitted. Every row whose
        stencil is narrower is refitted at that radius, on k vertices spread within it, at its
        order where that resolves the surface there, else order 2 (:mod:`torch_lbo.fit.min_radius`;
        no referee). For scans whose detail the mesh does not resolve: H then agrees across
        triangulations of the same scan (the bunny of ``tests/data`` retriangulated, 95th
        percentile of the change of H 0.7-0.8 of its median at 6 mean edge lengths, against 2.2-5.1 by
        default, docs/local-fit.md), but the operator converges to the surface smoothed at that
        length, not to the surface. None (default): the mesh's own spacing.
    max_memory : float, optional
        Bytes the build may use at its peak (default: 80% of the memory available). The entries
        are estimated from a sample of rows before any geodesic work; a build that would not fit
        raises :class:`torch_lbo.OperatorTooLarge` (a ``MemoryError``) naming the knobs.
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
    row_order : (R,) int8 tensor or None, the polynomial degree each row reproduces exactly
        (``"fit"`` and the corrected methods: the method's order where nothing fell back)
    row_fallback : (R,) int8 tensor, ``"fit"`` only: why each row fell back (codes and names in
        :mod:`torch_lbo.fit.reasons`; counts by :func:`torch_lbo.fit.fallback_summary`); absent
        from files saved before it (``getattr(op, "row_fallback", None)``)
    method : str, the method built; ``symmetric`` and ``role`` come from its record
    W, M : for a symmetric method, the symmetric stiffness W (sparse CSR, the pattern of the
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

    def __init__(self, vertices: Any, faces: Any = None, *, method: str | None = None, **options: Any) -> None:
        super().__init__()
        self._adopt(build_operator(vertices, faces, BuildOptions.create(method, **options)))

    def _adopt(self, built: BuiltOperator) -> None:
        """Register a build's arrays as buffers and its attributes as plain attributes."""
        dtype = built.values.dtype
        self._register_csr(built.indptr, built.indices, built.values, built.rows, built.n_vertices)
        self.register_buffer("t", None if built.t is None else torch.as_tensor(built.t))
        self.register_buffer("r", torch.as_tensor(built.r))
        # the lumped mass (A(p)/3, or the method's own), for inner products <f, g>_M (regularizers, spectra)
        self.register_buffer("mass", torch.as_tensor(built.mass).to(dtype))
        self.register_buffer("ball_size", torch.as_tensor(np.asarray(built.ball_sizes, dtype=np.int64)))
        self.register_buffer("reaches_boundary", torch.as_tensor(built.reaches_boundary))
        if built.stiffness is not None:
            self.register_buffer("W_values", built.stiffness)
        if built.row_order is not None:
            self.register_buffer("row_order", torch.as_tensor(built.row_order))
        if built.row_fallback is not None:
            self.register_buffer("row_fallback", torch.as_tensor(built.row_fallback))
        self.set_extra_state(built.attributes)

    def get_extra_state(self) -> dict[str, Any]:
        """The plain attributes (method, scale, geodesic, ...) that ``state_dict`` carries."""
        return {"n_vertices": self.n_vertices, **{k: getattr(self, k) for k in ATTRIBUTES}}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        state = upgrade_attributes(state)
        for k in ATTRIBUTES:
            setattr(self, k, state.get(k))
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
        op.set_extra_state(extra)
        for name, value in state.items():
            if name == "correction_level":  # files written before `row_order`
                name, value = "row_order", row_order_from_level(value, op.method)
            if name != "_extra_state":
                op.register_buffer(name, value)
        return op

    @property
    def symmetric(self) -> bool:
        """L = M^-1 W with W symmetric (``W``, ``M``): the method's record says."""
        return METHODS[self.method].symmetric

    @property
    def role(self) -> str:
        """``"pointwise"`` or ``"diffusion"``, from the method's record in :data:`torch_lbo.METHODS`."""
        return METHODS[self.method].role

    @property
    def correction(self) -> str | None:
        """Deprecated: the old name of the method (``"gmls"``, None, ``"quartic"``...); use ``method``."""
        warnings.warn("`op.correction` is deprecated: use `op.method`", DeprecationWarning, stacklevel=2)
        return correction_of(self.method)

    @property
    def correction_level(self) -> torch.Tensor | None:
        """Deprecated: the per-row level in its old encoding; use ``row_order`` (the degree reached)."""
        warnings.warn("`op.correction_level` is deprecated: use `op.row_order`", DeprecationWarning, stacklevel=2)
        return level_from_row_order(getattr(self, "row_order", None), self.method)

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
        """The symmetric stiffness W of a symmetric method as a sparse CSR tensor (V, V); L = M^-1 W."""
        if not self.symmetric:
            raise AttributeError(
                f"`W` exists for symmetric methods only (this is method={self.method!r}): build with method='eq14-symmetric'"
            )
        return csr_tensor(self.crow_indices, self.col_indices, self.W_values, self.shape)

    @property
    def M(self) -> torch.Tensor:
        """The lumped mass as the diagonal of M in L = M^-1 W, shape (V,) (the ``mass`` buffer)."""
        return self.mass

    def save(self, path: str | Path) -> None:
        """Write the operator to ``path`` atomically (see :mod:`torch_lbo.storage.persistence`; ``~`` and
        environment variables are expanded)."""
        write_state(self.state_dict(), path)

    @classmethod
    def load(cls, path: str | Path) -> LocalizedLBO:
        """Read an operator written by :meth:`save` (``~`` and environment variables in ``path`` are
        expanded); ``ValueError`` on a corrupt or foreign file."""
        return cls.from_state_dict(read_state(path))

    def extra_repr(self) -> str:
        r, v = self.shape
        head = f"shape=({r}, {v}), nnz={self.nnz}, method={self.method!r}"
        if self.method == "fit":
            return f"{head}, order={self.order}"
        if "geodesic" not in METHODS[self.method].options:
            return head
        law = f"preset={self.preset!r}" if self.preset else "custom t"
        return f"{head}, {law}, scale={self.scale:.4g}, geodesic={self.geodesic!r}"


def localized_lbo(vertices: Any, faces: Any = None, *, method: str | None = None, **options: Any) -> torch.Tensor:
    """One call: the sparse COO operator, shape (V, V) or (R, V), coalesced.

    Takes the same keyword options as :class:`LocalizedLBO` (and builds no module); use the
    module to apply the operator repeatedly or inside a network.
    """
    built = build_operator(vertices, faces, BuildOptions.create(method, **options))
    row = np.repeat(np.arange(len(built.rows), dtype=np.int64), np.diff(built.indptr))
    index = torch.stack([torch.from_numpy(row), torch.from_numpy(built.indices.astype(np.int64))])
    shape = (len(built.rows), built.n_vertices)
    return torch.sparse_coo_tensor(index, built.values, shape, is_coalesced=True, check_invariants=False)


def diffusion_operator(
    vertices: Any, faces: Any = None, *, method: str = DEFAULT_DIFFUSION_METHOD, **options: Any
) -> LocalizedLBO:
    """The operator for diffusions, energies and eigenbases: a method of role ``"diffusion"``.

    By default the intrinsic Delaunay Laplacian (``method="intrinsic-delaunay"``): L = M^-1 W with
    W symmetric negative semi-definite and M the positive lumped mass, on the one-ring (~7 entries
    per row), defined on obtuse, sliver and non-manifold meshes, so its spectrum cannot grow and an
    explicit step or an energy costs what a cotan one does. At a non-manifold edge (3 or more
    triangles) every sheet that meets there is joined to the others through the edge (the
    tufted cover of Sharp & Crane 2020), so heat flows between all of them; zero-area triangles
    are accepted (robust-laplacian mollifies their edge lengths). ``method="eq14-symmetric"`` gives the
    paper's operator symmetrised (~300-700 entries per row; its eigenvalues want
    :func:`torch_lbo.spectral.eigs`' heat correction); distances are then chord lengths
    restricted to the surface unless ``geodesic=`` says otherwise. For the eigenbasis of a mesh,
    :func:`torch_lbo.spectral.eigs` ``(V, F, k=k)`` solves a high-order (P2) discretization instead.
    """
    if method not in METHODS or METHODS[method].role != "diffusion":
        names = [k for k, m in METHODS.items() if m.role == "diffusion"]
        raise ValueError(f"`method` of diffusion_operator must be a diffusion method {names}, got {method!r}")
    options.pop("correction", None)  # the old spelling of this function's fixed choice
    options.pop("symmetric", None)
    if "geodesic" in METHODS[method].options:
        options.setdefault("geodesic", "euclidean")
    return LocalizedLBO(vertices, faces, method=method, **options)


def tangent_frames(normals: np.ndarray) -> np.ndarray:
    """(V, 3, 3) frames, rows (basisX, basisY, normal), from unit normals (V, 3): basisX the x axis
    (the y axis where |n_x| >= 0.9) projected on the tangent plane, basisY = normal x basisX
    (DiffusionNet's rule, so that its models see the same frames)."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    cand = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    bx = cand - np.einsum("vd,vd->v", cand, n)[:, None] * n
    bx /= np.linalg.norm(bx, axis=1, keepdims=True)
    return np.stack([bx, np.cross(n, bx), n], axis=1)


class TangentGradient(torch.nn.Module):
    r"""The local fit's tangent gradient at the vertices: ``grad(f)`` of vertex values, as a Module.

    From the default operator's stencils and fit (:mod:`torch_lbo.fit.gradient`): exact for
    polynomials of degree <= ``order`` in each row's chart on a surface the chart fits exactly
    (any polynomial of degree <= order on a plane), O(h^order) on smooth surfaces.

    Attributes: ``frames`` (V, 3, 3), rows basisX, basisY, normal (:func:`tangent_frames` of the
    fitted surface's normals, or of ``normals``); ``grad_x``, ``grad_y`` (SparseOperators (V, V)),
    the components of the gradient along basisX and basisY; ``row_order`` (V,) int8, the order
    each row used (order, 2, 1; -1 for a vertex without neighbours).

    ``grad(f)``: f (V,), (V, C) or (B, V, C) -> (V, 2), (V, C, 2) or (B, V, C, 2), the components
    in the frames; ``grad.ambient(f)`` the same as 3-vectors (..., 3). Both differentiable in f.
    """

    frames: torch.Tensor
    row_order: torch.Tensor

    def __init__(
        self, vertices: Any, faces: Any = None, *, order: int = 4, normals: Any = None, dtype=torch.float64
    ) -> None:
        super().__init__()
        from .fit.gradient import fit_gradient

        v, f = check_mesh(*mesh_arrays(vertices, faces))
        indptr, cols, values, fitted, level = fit_gradient(v, f, order=order)
        if normals is not None:
            normals = np.asarray(as_numpy(normals, "normals"), dtype=np.float64)
            if normals.shape != v.shape or not np.isfinite(normals).all():
                raise ValueError(f"`normals` must be finite and of shape {v.shape}, got {normals.shape}")
        frames = tangent_frames(fitted if normals is None else normals)
        row = np.repeat(np.arange(len(v)), np.diff(indptr))
        self.grad_x = CSROperator(indptr, cols, np.einsum("ed,ed->e", values, frames[row, 0]), len(v), dtype)
        self.grad_y = CSROperator(indptr, cols, np.einsum("ed,ed->e", values, frames[row, 1]), len(v), dtype)
        self.register_buffer("frames", torch.as_tensor(frames).to(dtype))
        self.register_buffer("row_order", torch.as_tensor(level))
        self.order = int(order)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return torch.stack([self.grad_x(f), self.grad_y(f)], dim=-1)

    def get_extra_state(self) -> dict[str, Any]:
        return {"order": self.order, "n_vertices": self.grad_x.n_vertices}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.order = int(state["order"])

    def save(self, path: str | Path) -> None:
        """Write the gradient to ``path`` atomically (the operator file format)."""
        write_state(self.state_dict(), path)

    @classmethod
    def load(cls, path: str | Path) -> TangentGradient:
        """Read a gradient written by :meth:`save`; ValueError on a corrupt or foreign file."""
        state = read_state(path)
        if "frames" not in state or "grad_x.crow_indices" not in state:
            raise ValueError(f"{str(path)!r} is not a TangentGradient file (no frames or grad_x buffers)")
        grad = cls.__new__(cls)
        torch.nn.Module.__init__(grad)
        n = int(state["_extra_state"]["n_vertices"])
        for name in ("grad_x", "grad_y"):
            crow, col, val = (state[f"{name}.{b}"] for b in ("crow_indices", "col_indices", "values"))
            setattr(grad, name, CSROperator(crow.numpy(), col.numpy(), val.numpy(), n, val.dtype))
        grad.register_buffer("frames", state["frames"])
        grad.register_buffer("row_order", state["row_order"])
        grad.set_extra_state(state["_extra_state"])
        return grad

    def ambient(self, f: torch.Tensor) -> torch.Tensor:
        """The gradient as 3-vectors: (..., V, [C,] 3) = g_x basisX + g_y basisY."""
        g = self(f)
        shape = (-1, 2, 3) if f.dim() == 1 else (-1, 1, 2, 3)
        basis = self.frames[:, :2].to(g.dtype).reshape(shape)
        return (g.unsqueeze(-1) * basis).sum(-2)

    def ambient_matrices(self) -> tuple:
        """The ambient components (x, y, z) of the gradient as three scipy CSR matrices (V, V)."""
        import scipy.sparse as sp

        crow, col = self.grad_x.crow_indices.cpu().numpy(), self.grad_x.col_indices.cpu().numpy()
        row = np.repeat(np.arange(len(crow) - 1), np.diff(crow))
        frames = self.frames.detach().cpu().double().numpy()
        gx, gy = self.grad_x.values.detach().cpu().double().numpy(), self.grad_y.values.detach().cpu().double().numpy()
        values = gx[:, None] * frames[row, 0] + gy[:, None] * frames[row, 1]
        shape = (len(crow) - 1, self.grad_x.n_vertices)
        return tuple(sp.csr_matrix((values[:, d], col, crow), shape=shape) for d in range(3))

    def extra_repr(self) -> str:
        return f"vertices={self.grad_x.n_vertices}, nnz={self.grad_x.nnz}, order={self.order}"


def tangent_gradient(vertices: Any, faces: Any = None, **options: Any) -> TangentGradient:
    """One call for :class:`TangentGradient` ``(vertices, faces, **options)``."""
    return TangentGradient(vertices, faces, **options)
