"""The build pipeline: from (vertices, faces, options) to the arrays of a built operator.

mesh -> checks -> the method's builder (parameters, neighbours/distances, weights) -> storage:

1. checks: :func:`torch_lbo.mesh.checks.check_mesh`, ``rows``, and the options
   (:meth:`torch_lbo.methods.BuildOptions.create`);
2. the lumped mass A(p)/3, once, for every stage;
3. the builder of the method's record in :data:`torch_lbo.METHODS` (its own parameters, memory
   guard, neighbourhoods and weights), returning :class:`torch_lbo.methods.RowWeights`;
4. storage: a :class:`BuiltOperator` of plain arrays, which :class:`torch_lbo.LocalizedLBO`
   registers as buffers, :func:`torch_lbo.localized_lbo` turns into a COO tensor and
   :mod:`torch_lbo.storage.persistence` writes and reads.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .mesh.checks import check_mesh, check_rows, mesh_arrays
from .mesh.geometry import lumped_mass
from .methods import BuildOptions, user_stacklevel

__all__ = ["ATTRIBUTES", "BuiltOperator", "build_operator"]

log = logging.getLogger(__name__)

#: The plain attributes of a built operator (the module's extra state).
ATTRIBUTES = ("method", "scale", "geodesic", "preset", "order", "all_rows", "build_seconds")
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
    t : (V,) float64 or None, r : (R,) float64, the kernel times and each row's neighbourhood
        radius (the local fit has no t; its r is each stencil's radius)
    mass : (V,) float64, the lumped mass A(p)/3
    ball_sizes : (R,) int64, the vertices of each row's neighbourhood, the vertex itself included
    reaches_boundary : (R,) bool, rows whose neighbourhood holds a boundary vertex
    stiffness : (nnz,) tensor or None, the values of W (same pattern as L) of a symmetric method
    row_order : (R,) int8 or None, the polynomial degree each row reproduces exactly
    attributes : dict, the plain facts of :data:`ATTRIBUTES`
    row_fallback : (R,) int8 or None, why each row fell back (``"fit"``: :mod:`torch_lbo.fit.reasons`)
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
    row_order: np.ndarray | None = None
    attributes: dict[str, Any] = field(default_factory=dict)
    row_fallback: np.ndarray | None = None


def _fallback_remedy(method: str, reached: int, min_radius: float | None = None) -> str:
    """What to do about rows that fell back to degree ``reached`` (the lowest one reached)."""
    if method == "fit" and reached >= 2 and min_radius is not None:
        return (
            f"at min_radius={min_radius:g} those rows' surface is not smooth to that degree over the whole radius "
            "(a scan's detail): a smaller min_radius keeps more of them, order=2 builds degree 2 on every row"
        )
    if method == "fit" and reached >= 2:
        return (
            f"pass order={reached} to build that degree on every row without this warning, or use a finer mesh "
            "of the surface where op.row_order is low to keep the higher degree; on a scan, min_radius= a few "
            "mean edge lengths measures every row at that length of the surface, the same on any triangulation"
        )
    if method == "fit":
        return "use a finer or repaired mesh where op.row_order is 0 (positive kernels there, exact on constants only)"
    if method == "eq14-quartic" and reached >= 2:
        return (
            "pass method='eq14-quadratic' to build degree 2 on every row, or use a finer mesh where op.row_order is low"
        )
    return "use the default method='fit', or a finer mesh where op.row_order is low"


def _warn_fallbacks(row_order: np.ndarray, asked: int, method: str, min_radius: float | None = None) -> None:
    """One warning, at the caller's line, when many rows reproduce a lower degree than asked."""
    lower = int((row_order < asked).sum())
    if len(row_order) and lower > _FALLBACK_WARN * len(row_order):
        values, counts = np.unique(row_order, return_counts=True)
        detail = ", ".join(f"{c} at degree {v}" for v, c in zip(values.tolist(), counts.tolist(), strict=True))
        reached = int(row_order[row_order >= 0].min()) if (row_order >= 0).any() else 0
        warnings.warn(
            f"method={method!r}: {lower} of {len(row_order)} rows ({lower / len(row_order):.0%}) fell back below "
            f"degree {asked} ({detail}): the mesh is too coarse or sharp there to resolve degree {asked} "
            f"(op.row_order has each row's degree: a row is exact on the polynomials of its degree). To act on it: "
            f"{_fallback_remedy(method, reached, min_radius)}",
            stacklevel=user_stacklevel(),
        )


def build_operator(vertices: Any, faces: Any = None, options: BuildOptions | None = None) -> BuiltOperator:
    """Build the operator's arrays.

    Parameters
    ----------
    vertices, faces : the mesh, as for :class:`torch_lbo.LocalizedLBO` (a mesh object with
        ``faces`` left out, or arrays)
    options : :class:`torch_lbo.methods.BuildOptions`, the default method's defaults when None
    """
    start = time.perf_counter()
    options = BuildOptions.create() if options is None else options
    v, f = check_mesh(*mesh_arrays(vertices, faces), allow_flat=options.record.accepts_flat_faces)
    n = v.shape[0]
    row_idx = check_rows(options.rows, n)
    all_rows = row_idx is None
    if all_rows:
        row_idx = np.arange(n, dtype=np.int64)
    mass = lumped_mass(v, f)
    record = options.record
    built = record.load_builder()(v, f, row_idx, mass, options)
    if built.mass is not None:  # the method's own quadrature (e.g. of an intrinsic triangulation)
        mass = np.asarray(built.mass, dtype=np.float64)
    if built.row_order is not None:
        asked = options.order if options.method == "fit" else record.consistency_order
        _warn_fallbacks(built.row_order, asked, options.method, options.min_radius)
    dtype = options.dtype
    values = torch.from_numpy(built.values).to(dtype)
    stiffness = None if built.stiffness is None else torch.from_numpy(built.stiffness).to(dtype)
    seconds = time.perf_counter() - start
    attributes = {
        "method": options.method,
        "scale": built.details.get("scale"),
        "geodesic": built.details.get("geodesic"),
        "preset": built.details.get("preset"),
        "order": options.order if options.method == "fit" else None,
        "all_rows": all_rows,
        "build_seconds": seconds,
    }
    log.info(
        "built %s operator: %d x %d, %d nonzeros (mean %.1f per row), %.2f s",
        options.method,
        len(row_idx),
        n,
        len(built.indices),
        len(built.indices) / max(len(row_idx), 1),
        seconds,
    )
    return BuiltOperator(
        built.indptr,
        built.indices,
        values,
        row_idx,
        n,
        built.t,
        built.radius,
        mass,
        built.ball_sizes,
        built.reaches_boundary,
        stiffness,
        built.row_order,
        attributes,
        built.row_fallback,
    )
