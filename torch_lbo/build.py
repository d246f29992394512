"""The build pipeline: from (vertices, faces, options) to the arrays of a built operator.

mesh -> checks -> parameters -> neighbours/distances -> weights -> storage, one stage per line
of :func:`build_operator`:

1. checks: :func:`torch_lbo.mesh_checks.check_mesh` and the option checks of this module;
2. parameters: the variant's rule (:data:`torch_lbo.parameters.VARIANT_RULES`) turned into t and
   r by :func:`torch_lbo.parameters.resolve_parameters`; the memory guard;
3. neighbours/distances: :func:`torch_lbo.geodesics.truncated_distances` with the chosen backend;
4. weights: :mod:`torch_lbo.assembly` (eq. (14), symmetric, corrected);
5. storage: a :class:`BuiltOperator` of plain arrays, which :class:`torch_lbo.LocalizedLBO`
   registers as buffers, :func:`torch_lbo.localized_lbo` turns into a COO tensor and
   :mod:`torch_lbo.persistence` writes and reads.

The lumped mass A(p)/3 is computed once per build and shared by every stage.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .assembly import assemble, corrected_assemble, symmetric_assemble
from .correction import CORRECTIONS, log_levels
from .fit_build import fit_rows
from .geodesics import BACKENDS, TruncatedBalls, truncated_distances
from .geometry import boundary_vertices, one_ring_areas, vertex_components, vertex_normals
from .local_fit import SurfaceGraph, default_boundary_order, default_neighbours
from .memory import check_build_memory, estimate_entries
from .mesh_checks import check_manifold_edges, check_mesh, check_rows, mesh_arrays
from .parameters import VARIANT_RULES, resolve_parameters

__all__ = ["DEFAULT_OPERATOR", "KERNEL_OPTIONS", "OPERATORS", "BuiltOperator", "build_operator", "variant_of"]

log = logging.getLogger(__name__)

#: The operators ``correction=`` selects: name -> what it is (docs/operator.md).
OPERATORS: dict[str | None, str] = {
    "gmls": "local polynomial fit of order 4 (GMLS) on 28 surface neighbours, per-row order choice: the default",
    None: "eq. (14) of Li, Xu & Zhang (2015), the paper's operator (positive kernel; symmetric=True for spectra)",
    "quadratic": "eq. (14) with moment-corrected weights, exact on degree 1-2 in tangent coordinates",
    "quartic": "eq. (14) with moment-corrected weights, exact on degree 1-4 in tangent coordinates",
}
#: What ``LocalizedLBO(V, F)`` builds.
DEFAULT_OPERATOR = "gmls"
#: Options of the heat-kernel operators (eq. (14) and its corrections) only; with
#: ``correction="auto"`` giving one of them selects eq. (14).
KERNEL_OPTIONS = ("preset", "beta", "gamma", "t", "r", "eta", "scale", "geodesic", "symmetric")
# Defaults of the kernel options when the heat-kernel operator is built.
_KERNEL_DEFAULTS = {"preset": "unstructured", "eta": 1e-4, "scale": "auto", "geodesic": "exact"}
# A fallback to a lower order on more than this share of the rows is reported as a warning.
_FALLBACK_WARN = 0.1


@dataclass
class BuiltOperator:
    """Everything a build produces, as plain arrays (NumPy for the pattern, torch for values).

    Attributes
    ----------
    indptr : (R+1,) int64, indices : (nnz,) int32 sorted per row, values : (nnz,) tensor in the
        requested dtype: the operator L in CSR layout
    rows : (R,) int64, the built rows
    n_vertices : int
    t : (V,) float64 or None, r : (R,) float64, the kernel times and truncation radii (the local
        fit has no t; its r is each stencil's radius)
    mass : (V,) float64, the lumped mass A(p)/3
    ball_sizes : (R,) int64, |V_r(x)| of every built row, the vertex itself included
    reaches_boundary : (R,) bool, rows whose ball holds a boundary vertex
    stiffness : (nnz,) tensor or None, the values of W (same pattern as L) for ``symmetric=True``
    correction_level : (R,) int8 or None, the per-row level of a corrected build
    attributes : dict of the plain options that describe the build (scale, geodesic, preset,
        symmetric, correction, all_rows, build_seconds)
    """

    indptr: np.ndarray
    indices: np.ndarray
    values: torch.Tensor
    rows: np.ndarray
    n_vertices: int
    t: np.ndarray | None
    r: np.ndarray
    mass: np.ndarray
    ball_sizes: np.ndarray
    reaches_boundary: np.ndarray
    stiffness: torch.Tensor | None = None
    correction_level: np.ndarray | None = None
    attributes: dict[str, Any] = field(default_factory=dict)


def variant_of(symmetric: bool, correction: str | None) -> str:
    """The name of the variant, the key of the parameter rules and of the memory guard."""
    if correction == "gmls":
        return "fit"
    return "symmetric" if symmetric else ("corrected" if correction is not None else "plain")


def resolve_operator(correction: str | None, kernel_options: dict[str, Any]) -> str | None:
    """The operator to build: ``"auto"`` is the default unless a kernel option is given (then eq. (14))."""
    given = sorted(k for k, val in kernel_options.items() if val is not None and val is not False)
    if correction == "auto":
        return None if given else DEFAULT_OPERATOR
    if correction not in OPERATORS:
        names = ", ".join(repr(k) for k in OPERATORS)
        raise ValueError(f"`correction` must be 'auto' or one of {names}, got {correction!r}")
    if correction == "gmls" and given:
        raise ValueError(
            f"{', '.join(f'`{k}`' for k in given)} only apply to the heat-kernel operators: the local fit "
            "('gmls') has no kernel time, radius or geodesics; pass correction=None for eq. (14)"
        )
    return correction


def _warn_fallbacks(level: np.ndarray, fell: np.ndarray, name: str) -> None:
    """One warning (and one log line) when many rows (``fell``, bool per row) fell back from what was asked."""
    lower = int(fell.sum())
    if len(level) and lower > _FALLBACK_WARN * len(level):
        values, counts = np.unique(level, return_counts=True)
        detail = ", ".join(f"{c} at level {v}" for v, c in zip(values.tolist(), counts.tolist(), strict=True))
        warnings.warn(
            f"{name}: {lower} of {len(level)} rows ({lower / len(level):.0%}) fell back below what was asked "
            f"({detail}): the mesh is coarse or sharp for this operator there (op.correction_level per row)",
            stacklevel=4,
        )


def _check_options(
    f: np.ndarray, n: int, geodesic: str, dtype: Any, rows: Any, symmetric: bool, correction: str | None
) -> np.ndarray | None:
    if geodesic not in BACKENDS:
        raise ValueError(f"`geodesic` must be one of {tuple(BACKENDS)}, got {geodesic!r}")
    if BACKENDS[geodesic].needs_manifold:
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
    return row_idx


def _reaches_boundary(balls: TruncatedBalls, faces: np.ndarray, n: int) -> np.ndarray:
    """(R,) bool: rows whose ball contains a boundary vertex (its kernel is cut on one side)."""
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[boundary_vertices(faces)] = True
    if len(balls.indices) == 0:
        return np.zeros(len(balls.indptr) - 1, dtype=bool)
    # every ball holds at least its own vertex, so no row is empty and reduceat is exact
    return np.logical_or.reduceat(on_boundary[balls.indices], balls.indptr[:-1])


def build_operator(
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
) -> BuiltOperator:
    """Build the operator's arrays; the options are those of :class:`torch_lbo.LocalizedLBO`.

    ``vertices`` may be a mesh object (a ``trimesh.Trimesh``, a :class:`torch_lbo.LoadedMesh`,
    anything with ``.vertices`` and ``.faces``) with ``faces`` left out.
    """
    start = time.perf_counter()
    # 1. checks
    v, f = check_mesh(*mesh_arrays(vertices, faces))
    n = v.shape[0]
    kernel = {
        "preset": preset,
        "beta": beta,
        "gamma": gamma,
        "t": t,
        "r": r,
        "eta": eta,
        "scale": scale,
        "geodesic": geodesic,
        "symmetric": symmetric,
    }
    correction = resolve_operator(correction, kernel)
    if correction == "gmls":
        return _build_fit(v, f, rows, dtype, order, workers, progress, max_memory, start)
    preset, eta, scale, geodesic = (
        _KERNEL_DEFAULTS[k] if kernel[k] is None else kernel[k] for k in ("preset", "eta", "scale", "geodesic")
    )
    if correction is None and not BACKENDS.get(geodesic, BACKENDS["exact"]).converges_uncorrected:
        warnings.warn(
            f"eq. (14) with geodesic={geodesic!r} does not converge: its distances are a few percent short near "
            "the source (measured: 20% max error of H on the demo's 2,562-vertex sphere, 0.33 -> 0.11 under "
            "refinement on random-point spheres); use the default operator, or geodesic='exact'",
            stacklevel=3,
        )
    row_idx = _check_options(f, n, geodesic, dtype, rows, symmetric, correction)
    all_rows = row_idx is None
    if all_rows:
        row_idx = np.arange(n, dtype=np.int64)
    # 2. parameters (the mass once, for every stage)
    ring_areas = one_ring_areas(v, f)
    mass = ring_areas / 3.0
    variant = variant_of(symmetric, correction)
    rule = VARIANT_RULES[variant]
    params = resolve_parameters(
        v,
        f,
        row_idx,
        preset=preset,
        beta=beta,
        gamma=gamma,
        t=t,
        r=r,
        eta=eta,
        scale=scale,
        law_factor=rule.law_factor,
        radius_in_sqrt_t=rule.radius_in_sqrt_t,
        ring_areas=ring_areas,
    )
    check_build_memory(estimate_entries(v, row_idx, params.r, symmetric), max_memory, variant)
    # 3. neighbours and distances; a float32 eq. (14) keeps float32 distances: they become its
    # values in place
    labels = vertex_components(n, f)
    plain32 = dtype == torch.float32 and variant == "plain"
    balls = truncated_distances(
        v,
        f,
        row_idx,
        params.r,
        geodesic,
        progress=progress,
        workers=workers,
        distance_dtype=np.float32 if plain32 else np.float64,
        labels=labels,
    )
    ball_sizes = balls.sizes
    reaches_boundary = _reaches_boundary(balls, f, n)
    # 4. weights
    stiffness = level = None
    if variant == "symmetric":
        indptr, cols, w_vals = symmetric_assemble(balls, params, mass)
        del balls
        stiffness = torch.from_numpy(w_vals).to(dtype)  # shares w_vals' memory in float64: not in place below
        vals = w_vals / mass[np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))]
    else:
        if variant == "corrected":
            vals, level = corrected_assemble(balls, params, mass, v, vertex_normals(v, f), correction)
            log_levels(level, correction)
            _warn_fallbacks(level, level != 0, f"moment correction ({correction})")
        else:
            # in place: the distances become the values, no second 8 bytes per entry
            vals = assemble(balls, params, mass, overwrite=True)
        indptr, cols = balls.indptr, balls.indices
        del balls
    values = torch.from_numpy(vals).to(dtype)
    del vals
    seconds = time.perf_counter() - start
    attributes = {
        "scale": params.scale,
        "geodesic": geodesic,
        "preset": preset if (t is None and beta is None) else None,
        "symmetric": bool(symmetric),
        "correction": correction,
        "order": None,
        "all_rows": all_rows,
        "build_seconds": seconds,
    }
    log.info(
        "built %s operator: %d x %d, %d nonzeros (mean ball %.1f vertices), %s geodesics, %.2f s",
        variant,
        len(row_idx),
        n,
        len(cols),
        ball_sizes.mean() if len(ball_sizes) else 0.0,
        geodesic,
        seconds,
    )
    return BuiltOperator(
        indptr,
        cols,
        values,
        row_idx,
        n,
        params.t,
        params.r,
        mass,
        ball_sizes,
        reaches_boundary,
        stiffness,
        level,
        attributes,
    )


def _build_fit(
    v: np.ndarray,
    f: np.ndarray,
    rows: Any,
    dtype: Any,
    order: int,
    workers: int | None,
    progress: bool | None,
    max_memory: float | None,
    start: float,
) -> BuiltOperator:
    """The local-fit pipeline: checks -> stencil size -> surface neighbours and weights -> storage."""
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise TypeError(f"`dtype` must be a floating torch.dtype, got {dtype!r}")
    n = v.shape[0]
    row_idx = check_rows(rows, n)
    all_rows = row_idx is None
    if all_rows:
        row_idx = np.arange(n, dtype=np.int64)
    if isinstance(order, bool) or order not in (2, 3, 4, 5, 6):
        raise ValueError(f"`order` must be an integer in 2..6, got {order!r}")
    # boundary rows get a larger stencil (the next even order): count them
    graph = SurfaceGraph(v, f)
    n_b = int(graph.on_boundary[row_idx].sum())
    k_in, k_b = default_neighbours(order), default_neighbours(default_boundary_order(order))
    check_build_memory((len(row_idx) - n_b) * float(k_in) + n_b * float(k_b), max_memory, "fit")
    indptr, cols, vals, level, radius, reaches = fit_rows(v, f, row_idx, order, workers, progress, graph)
    _warn_fallbacks(level, level < order, f"local fit (order {order})")
    seconds = time.perf_counter() - start
    attributes = {
        "scale": None,
        "geodesic": None,
        "preset": None,
        "symmetric": False,
        "correction": "gmls",
        "order": order,
        "all_rows": all_rows,
        "build_seconds": seconds,
    }
    log.info(
        "built local-fit operator: %d x %d, %d nonzeros, order %d, %.2f s", len(row_idx), n, len(cols), order, seconds
    )
    return BuiltOperator(
        indptr,
        cols,
        torch.from_numpy(vals).to(dtype),
        row_idx,
        n,
        None,
        radius,
        one_ring_areas(v, f) / 3.0,
        np.diff(indptr),
        reaches,
        None,
        level,
        attributes,
    )
