"""The operators the library builds: one record per method in :data:`METHODS`, and the build options.

``method=`` selects a record; :class:`BuildOptions` is the one frozen set of options a build is
given (every keyword of :class:`torch_lbo.LocalizedLBO`), checked once here. The build
(:mod:`torch_lbo.build`), the memory guard, the CLI and docs/operator.md read the records;
adding a method is one record here and one builder. This module imports neither torch nor any
builder, so that ``torch-lbo --help`` lists the methods cheaply; builders are named by path.
"""

from __future__ import annotations

import difflib
import importlib
import numbers
import os
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

__all__ = [
    "DEFAULT_DIFFUSION_METHOD",
    "DEFAULT_METHOD",
    "KERNEL_OPTIONS",
    "METHODS",
    "BuildOptions",
    "Method",
    "RowWeights",
    "correction_of",
    "methods_table",
    "level_from_row_order",
    "row_order_from_level",
    "upgrade_attributes",
    "user_stacklevel",
]

#: The options of the heat-kernel methods (eq. (14) and its variants) only.
KERNEL_OPTIONS = ("preset", "beta", "gamma", "t", "r", "eta", "scale", "geodesic")
#: the options of the local fit (method "fit")
_FIT_OPTIONS = ("order", "referee", "min_radius")
# What the heat-kernel methods use for a kernel option left out (docs/operator.md).
_KERNEL_DEFAULTS = {"preset": "unstructured", "eta": 1e-4, "scale": "auto", "geodesic": "exact"}


@dataclass(frozen=True)
class Method:
    """One operator the library builds.

    Attributes
    ----------
    name : the value of ``method=``
    description : one line, for the CLI and the docs table
    builder : ``"module:function"``, the function that builds the rows' weights
        (``builder(vertices, faces, rows, mass, options) -> RowWeights``)
    role : ``"pointwise"`` (consistent values: curvature, features) or ``"diffusion"`` (a
        spectrum that cannot grow: diffusions, energies, eigenbases)
    symmetric : L = M^-1 W with W symmetric (``op.W``, ``op.M``), so that eigenbases exist
    consistency_order : the degree of the polynomials (in tangent coordinates) each row is built to
        differentiate exactly on a resolved surface; 0 for the positive kernels (constants only)
    entries_per_row : what to expect, in words
    bytes_per_entry : peak bytes per stored entry during the build, the memory guard's figure
        (measured by ``benchmarks/bench_memory.py``, with room over the largest peak)
    options : the method-specific options it accepts (beyond rows, dtype, progress, workers,
        max_memory)
    reference : where the method comes from
    accepts_flat_faces : the builder handles zero-area triangles (the mesh checks let them through)
    """

    name: str
    description: str
    builder: str
    role: str
    symmetric: bool
    consistency_order: int
    entries_per_row: str
    bytes_per_entry: int
    options: tuple[str, ...]
    reference: str
    accepts_flat_faces: bool = False

    def load_builder(self) -> Callable[..., RowWeights]:
        """The builder function (imported on first use)."""
        module, _, name = self.builder.partition(":")
        return getattr(importlib.import_module(module), name)


_EQ14 = "Li, Xu & Zhang, Localized discrete Laplace-Beltrami operator over triangular mesh, CAGD 39 (2015), eq. (14)"

#: Every method, by the name ``method=`` takes. Bytes per entry: eq. (14) 13.4 measured (streamed
#: into its CSR, 12 at rest); symmetric 56-61 (W as COO plus the CSR of M^-1 W, on the estimate's
#: bound of twice the rows' entries); corrected 19.2 (blocks of rows); fit 29-44 (order 2 has half
#: the entries for the same O(V) arrays), 40,962- to 1,000,000-vertex meshes, docs/performance.md.
METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method(
            "fit",
            "local polynomial fit (GMLS) of order 4 on 28 surface neighbours, per-row order choice: the default",
            "torch_lbo.fit.build:build_fit",
            "pointwise",
            False,
            4,
            "28 (48 on boundary rows, up to 56 on retried ones)",
            56,
            ("order", "referee", "min_radius"),
            "generalised moving least squares on the surface (Liang & Zhao 2013; Mirzaei 2015); docs/local-fit.md",
        ),
        Method(
            "eq14",
            "eq. (14) of Li, Xu & Zhang (2015), the paper's operator: a positive heat kernel on geodesic balls",
            "torch_lbo.eq14.build:build_eq14",
            "pointwise",
            False,
            0,
            "the ball of radius r (eq. (22)): ~600 at 10k vertices, growing under refinement",
            16,
            KERNEL_OPTIONS,
            _EQ14,
        ),
        Method(
            "eq14-symmetric",
            "eq. (14) with one time per pair, L = M^-1 W, W symmetric negative semi-definite: diffusions and spectra",
            "torch_lbo.eq14.build:build_eq14",
            "diffusion",
            True,
            0,
            "the union of the balls: up to twice eq. (14)'s",
            64,
            KERNEL_OPTIONS,
            _EQ14 + "; symmetrised, docs/spectral.md",
        ),
        Method(
            "eq14-quadratic",
            "eq. (14) with moment-corrected weights, exact on degree 1-2 in tangent coordinates",
            "torch_lbo.eq14.build:build_eq14",
            "pointwise",
            False,
            2,
            "the ball of r = 6 sqrt(t) at half the law's t",
            24,
            KERNEL_OPTIONS,
            _EQ14 + "; moment correction, docs/beyond.md",
        ),
        Method(
            "eq14-quartic",
            "eq. (14) with moment-corrected weights, exact on degree 1-4 in tangent coordinates",
            "torch_lbo.eq14.build:build_eq14",
            "pointwise",
            False,
            4,
            "the ball of r = 6 sqrt(t) at half the law's t (~5x fewer than eq. (14))",
            24,
            KERNEL_OPTIONS,
            _EQ14 + "; moment correction, docs/beyond.md",
        ),
        Method(
            "intrinsic-delaunay",
            "linear FEM (cotan) on the intrinsic Delaunay triangulation of the tufted cover: the diffusion default",
            "torch_lbo.fem.intrinsic:build_intrinsic",
            "diffusion",
            True,
            0,  # exact on linear functions of flat meshes only: not pointwise consistent when curved
            "the one-ring: ~7 on manifold meshes",
            64,
            (),
            "Sharp & Crane, A Laplacian for nonmanifold triangle meshes, SGP 2020 (robust-laplacian); docs/spectral.md",
            accepts_flat_faces=True,
        ),
    )
}
#: What :func:`torch_lbo.diffusion_operator` builds.
DEFAULT_DIFFUSION_METHOD = "intrinsic-delaunay"
#: What ``LocalizedLBO(V, F)`` builds.
DEFAULT_METHOD = "fit"

# The folder of the package: frames in it are the library's, not the caller's.
_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep


def _is_internal(filename: str) -> bool:
    """A frame of torch_lbo or of torch itself (``Module.__call__`` between a user and ``forward``)."""
    if filename.startswith(_PACKAGE_DIR):
        return True
    torch = sys.modules.get("torch")
    torch_dir = os.path.dirname(getattr(torch, "__file__", None) or "") if torch is not None else ""
    return bool(torch_dir) and filename.startswith(torch_dir + os.sep)


def user_stacklevel() -> int:
    """The ``stacklevel`` for ``warnings.warn`` that points at the first caller outside torch_lbo.

    Call it in the function that calls ``warnings.warn``: the warning then names the user's line
    whatever path led there (``LocalizedLBO(...)``, ``cached_operator``, ``mean_curvature``, a
    dataset tool), where a fixed count of frames would name the library's own line for all but one.
    """
    frame = sys._getframe(1)
    level = 1
    while frame.f_back is not None and _is_internal(frame.f_code.co_filename):
        frame = frame.f_back
        level += 1
    return level


# The deprecated ``correction=`` values and the methods they name.
_CORRECTION_METHODS = {"gmls": "fit", None: "eq14", "quadratic": "eq14-quadratic", "quartic": "eq14-quartic"}


@dataclass
class RowWeights:
    """What a builder returns: the built rows of L in CSR layout and what is known per row.

    Attributes
    ----------
    indptr : (R+1,) int64; indices : (nnz,) int32, sorted per row; values : (nnz,) float64 (float32
        for a float32 eq. (14)) ndarray, the entries of L
    radius : (R,) float64, each row's neighbourhood radius (eq. (14)'s r, the fit's stencil radius)
    ball_sizes : (R,) int64, the vertices of each row's neighbourhood, the vertex itself included
    reaches_boundary : (R,) bool, rows whose neighbourhood holds a boundary vertex
    t : (V,) float64 kernel times, or None (no kernel)
    stiffness : (nnz,) float64 ndarray or None, W of a symmetric method (L's pattern)
    row_order : (R,) int8 or None, the polynomial degree each row reproduces exactly (the method's
        ``consistency_order`` where nothing fell back)
    row_fallback : (R,) int8 or None, why each row fell back (the local fit's codes,
        :mod:`torch_lbo.fit.reasons`)
    mass : (V,) float64 or None, the method's own positive lumped mass (None: the mesh's A(p)/3)
    details : plain facts of the build for the module's attributes (scale, geodesic, preset)
    """

    indptr: Any
    indices: Any
    values: Any
    radius: Any
    ball_sizes: Any
    reaches_boundary: Any
    t: Any = None
    stiffness: Any = None
    row_order: Any = None
    details: dict[str, Any] = field(default_factory=dict)
    mass: Any = None
    row_fallback: Any = None


@dataclass(frozen=True, eq=False)
class BuildOptions:
    """Every option of a build, checked; one instance is passed down the whole pipeline.

    The meaning of each option is documented once, on :class:`torch_lbo.LocalizedLBO`. Make one
    with :meth:`create`, which checks the values, fills the method's defaults and turns the
    deprecated ``correction=`` and ``symmetric=`` into ``method=``.
    """

    method: str = DEFAULT_METHOD
    rows: Any = None
    dtype: Any = None
    progress: bool | None = None
    workers: int | None = None
    max_memory: float | None = None
    order: int = 4
    referee: bool | None = None
    min_radius: float | None = None
    preset: str | None = None
    beta: float | None = None
    gamma: float | None = None
    t: Any = None
    r: Any = None
    eta: float | None = None
    scale: Any = None
    geodesic: str | None = None

    @property
    def record(self) -> Method:
        """The method's record in :data:`METHODS`."""
        return METHODS[self.method]

    @classmethod
    def create(cls, method: str | None = None, **options: Any) -> BuildOptions:
        """Checked options from the keywords of :class:`torch_lbo.LocalizedLBO`.

        ``method=None`` is ``"fit"``, or ``"eq14"`` (with a ``DeprecationWarning``) when a
        heat-kernel option is given.
        """
        known = {f.name for f in fields(cls)} | {"correction", "symmetric"}
        for name in options:
            if name not in known:
                close = difflib.get_close_matches(name, sorted(known), n=1)
                hint = f"; did you mean `{close[0]}`?" if close else ""
                raise TypeError(f"unknown build option `{name}`{hint} (the options: {', '.join(sorted(known))})")
        method = _method_from_deprecated(method, options)
        kernel_given = sorted(k for k in KERNEL_OPTIONS if options.get(k) is not None)
        if method is None:
            method = DEFAULT_METHOD
            if kernel_given:
                method = "eq14"
                warnings.warn(
                    f"{', '.join(f'`{k}`' for k in kernel_given)} selected eq. (14) without `method=`: "
                    "pass method='eq14' (a later release will refuse kernel options for the default 'fit')",
                    DeprecationWarning,
                    stacklevel=user_stacklevel(),
                )
        if method not in METHODS:
            close = difflib.get_close_matches(str(method), list(METHODS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"`method` must be one of {', '.join(map(repr, METHODS))}, got {method!r}{hint}")
        record = METHODS[method]
        foreign = [k for k in (*KERNEL_OPTIONS, *_FIT_OPTIONS) if k not in record.options and _given(k, options)]
        if foreign:
            raise ValueError(_foreign_options_message(foreign, method))
        if "geodesic" in record.options:
            options = {**_KERNEL_DEFAULTS, **{k: v for k, v in options.items() if v is not None}}
        made = cls(method=method, **options)
        made._check()
        return made

    def _check(self) -> None:
        import torch  # the dtype check needs it; the CLI's listing of methods does not

        if self.dtype is None:
            object.__setattr__(self, "dtype", torch.float64)
        if not isinstance(self.dtype, torch.dtype) or not self.dtype.is_floating_point:
            raise TypeError(f"`dtype` must be a floating torch.dtype such as torch.float32, got {self.dtype!r}")
        w = self.workers
        if w is not None and (isinstance(w, bool) or not isinstance(w, numbers.Integral) or w < 1):
            raise ValueError(f"`workers` must be an integer >= 1 or None (every core), got {self.workers!r}")
        if isinstance(self.order, bool) or self.order not in (2, 3, 4, 5, 6):
            raise ValueError(f"`order` must be an integer in 2..6, got {self.order!r}")
        if self.referee is not None and not isinstance(self.referee, bool):
            raise TypeError(f"`referee` must be True, False or None (the method's default: on), got {self.referee!r}")
        if self.progress is not None and not isinstance(self.progress, bool):
            raise TypeError(f"`progress` must be True, False or None (automatic), got {self.progress!r}")
        if self.max_memory is not None and not float(self.max_memory) > 0:
            raise ValueError(f"`max_memory` must be a positive number of bytes or None, got {self.max_memory!r}")

    def cache_fields(self) -> dict[str, Any]:
        """The options that change the operator (the cache key): method, rows, dtype and the method's own."""
        keep = ("method", "rows", "dtype", *self.record.options)
        return {k: getattr(self, k) for k in keep}


def _listed(names: list[str] | tuple[str, ...]) -> str:
    """```a```, ```a` and `b```, ```a`, `b` and `c```."""
    quoted = [f"`{n}`" for n in names]
    return quoted[0] if len(quoted) == 1 else f"{', '.join(quoted[:-1])} and {quoted[-1]}"


def _foreign_options_message(foreign: list[str], method: str) -> str:
    """The error for options that ``method`` does not take, in the right number, with the fix."""
    one = len(foreign) == 1
    takes = _listed(METHODS[method].options) if METHODS[method].options else "none of the method options"
    takers = [m for m in METHODS if all(k in METHODS[m].options for k in foreign)]
    if method == "fit" and "eq14" in takers:
        fix = "pass method='eq14' for the paper's heat-kernel operator"
    elif takers:
        fix = f"drop {'it' if one else 'them'}, or pass a method that takes {'it' if one else 'them'} ({', '.join(map(repr, takers))})"
    else:
        fix = f"drop {'it' if one else 'them'}"
    return f"{_listed(foreign)} {'does' if one else 'do'} not apply to method={method!r} (it takes {takes}): {fix}"


def _given(name: str, options: dict[str, Any]) -> bool:
    value = options.get(name)
    return value is not None and not (name == "order" and value == 4)


def _method_from_deprecated(method: str | None, options: dict[str, Any]) -> str | None:
    """``correction=`` and ``symmetric=`` (deprecated) as a method name, with one warning each."""
    if "correction" in options:
        correction = options.pop("correction")
        if correction != "auto":
            if correction not in _CORRECTION_METHODS:
                names = ", ".join(repr(k) for k in ("auto", *_CORRECTION_METHODS))
                raise ValueError(f"`correction` (deprecated: use `method`) must be one of {names}, got {correction!r}")
            replacement = _CORRECTION_METHODS[correction]
            warnings.warn(
                f"`correction={correction!r}` is deprecated: use method={replacement!r}",
                DeprecationWarning,
                stacklevel=user_stacklevel(),
            )
            if method is not None and method != replacement:
                raise ValueError(f"`correction={correction!r}` and `method={method!r}` disagree: pass `method` only")
            method = replacement
        else:
            warnings.warn(
                "`correction='auto'` is deprecated: leave it out", DeprecationWarning, stacklevel=user_stacklevel()
            )
    if options.pop("symmetric", False):
        warnings.warn(
            "`symmetric=True` is deprecated: use method='eq14-symmetric'",
            DeprecationWarning,
            stacklevel=user_stacklevel(),
        )
        if method not in (None, "eq14", "eq14-symmetric"):
            raise ValueError(
                f"`symmetric=True` and method={method!r} do not combine: only eq. (14) has a symmetric variant"
            )
        method = "eq14-symmetric"
    return method


# The old per-row level of the corrected methods (0 as asked, 1 quadratic, 2 uncorrected) as a degree.
_LEVEL_DEGREES = {"eq14-quadratic": (2, 2, 0), "eq14-quartic": (4, 2, 0)}


def correction_of(method: str) -> str | None:
    """The deprecated ``correction=`` value that names ``method``."""
    return {m: c for c, m in _CORRECTION_METHODS.items()}.get(method, None)


def upgrade_attributes(state: dict[str, Any]) -> dict[str, Any]:
    """The attributes of an operator file written before ``method`` (``correction`` and ``symmetric``)."""
    if "method" in state:
        return state
    method = _CORRECTION_METHODS.get(state.get("correction"), "eq14")
    if method == "eq14" and state.get("symmetric"):
        method = "eq14-symmetric"
    return {**state, "method": method}


def row_order_from_level(level: Any, method: str) -> Any:
    """The ``row_order`` of a file that stored the old ``correction_level`` (a tensor, int8)."""
    if method not in _LEVEL_DEGREES:
        return level
    return level.new_tensor(_LEVEL_DEGREES[method])[level.long()]


def level_from_row_order(row_order: Any, method: str) -> Any:
    """The old ``correction_level`` encoding of ``row_order`` (deprecated accessor)."""
    if row_order is None or method not in _LEVEL_DEGREES:
        return row_order
    out = row_order.clone()
    top = _LEVEL_DEGREES[method][0]
    out[row_order == top] = 0
    out[(row_order == 2) & (row_order != top)] = 1
    out[row_order == 0] = 2
    return out


def methods_table() -> str:
    """The Markdown table of :data:`METHODS` that docs/operator.md holds (a test keeps them equal)."""
    head = "| `method=` | what | role | symmetric | exact degree | entries per row | build peak B/entry |\n"
    head += "|---|---|---|---|---|---|---|\n"
    rows = (
        f"| `{m.name}` | {m.description} | {m.role} | {'yes' if m.symmetric else 'no'} | {m.consistency_order} "
        f"| {m.entries_per_row} | {m.bytes_per_entry} |"
        for m in METHODS.values()
    )
    return head + "\n".join(rows) + "\n"
