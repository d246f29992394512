"""The builder of the heat-kernel methods ``"eq14"``, ``"eq14-symmetric"``, ``"eq14-quadratic"``, ``"eq14-quartic"``.

parameters (the method's rule, eq. (22), the memory guard) -> truncated geodesic balls -> weights.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..geodesics import BACKENDS, TruncatedBalls, truncated_distances
from ..memory import check_build_memory, estimate_entries
from ..mesh.checks import check_manifold_edges
from ..mesh.geometry import boundary_vertices, one_ring_areas, vertex_components, vertex_normals
from ..methods import BuildOptions, RowWeights, user_stacklevel
from .assembly import assemble, corrected_assemble, symmetric_assemble
from .moments import log_levels
from .parameters import METHOD_RULES, resolve_parameters

__all__ = ["build_eq14"]

# The moment-correction set of each corrected method.
_CORRECTION = {"eq14-quadratic": "quadratic", "eq14-quartic": "quartic"}


def _reaches_boundary(balls: TruncatedBalls, faces: np.ndarray, n: int) -> np.ndarray:
    """(R,) bool: rows whose ball contains a boundary vertex (its kernel is cut on one side)."""
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[boundary_vertices(faces)] = True
    if len(balls.indices) == 0:
        return np.zeros(len(balls.indptr) - 1, dtype=bool)
    # every ball holds at least its own vertex, so no row is empty and reduceat is exact
    return np.logical_or.reduceat(on_boundary[balls.indices], balls.indptr[:-1])


def build_eq14(
    vertices: np.ndarray, faces: np.ndarray, rows: np.ndarray, mass: np.ndarray, options: BuildOptions
) -> RowWeights:
    """Eq. (14) or one of its variants on the given rows.

    Parameters
    ----------
    vertices : (V, 3) float64, faces : (F, 3) int64, checked; rows : (R,) int64
    mass : (V,) float64, the lumped mass A(p)/3 (the quadrature of eq. (14))
    options : the build's options (the kernel options filled with their defaults)
    """
    import torch  # the float32 check only; torch is already imported by the build

    method, geodesic, n = options.method, options.geodesic, vertices.shape[0]
    if geodesic not in BACKENDS:
        raise ValueError(f"`geodesic` must be one of {tuple(BACKENDS)}, got {geodesic!r}")
    if method == "eq14" and not BACKENDS[geodesic].converges_uncorrected:
        warnings.warn(
            f"eq. (14) with geodesic={geodesic!r} does not converge: its distances are a few percent short near "
            "the source (measured: 20% max error of H on the demo's 2,562-vertex sphere, 0.33 -> 0.11 under "
            "refinement on random-point spheres); use the default operator, or geodesic='exact'",
            stacklevel=user_stacklevel(),
        )
    if BACKENDS[geodesic].needs_manifold:
        check_manifold_edges(faces)
    symmetric = options.record.symmetric
    if symmetric and len(rows) != n:
        raise ValueError("method='eq14-symmetric' needs every row (the union of the balls): do not pass `rows`")
    # parameters
    ring_areas = one_ring_areas(vertices, faces)
    rule = METHOD_RULES[method]
    params = resolve_parameters(
        vertices,
        faces,
        rows,
        preset=options.preset,
        beta=options.beta,
        gamma=options.gamma,
        t=options.t,
        r=options.r,
        eta=options.eta,
        scale=options.scale,
        law_factor=rule.law_factor,
        radius_in_sqrt_t=rule.radius_in_sqrt_t,
        ring_areas=ring_areas,
    )
    check_build_memory(estimate_entries(vertices, rows, params.r, symmetric), options.max_memory, method)
    # neighbours and distances; a float32 eq. (14) keeps float32 distances: they become its values in place
    plain32 = options.dtype == torch.float32 and method == "eq14"
    balls = truncated_distances(
        vertices,
        faces,
        rows,
        params.r,
        geodesic,
        progress=options.progress,
        workers=options.workers,
        distance_dtype=np.float32 if plain32 else np.float64,
        labels=vertex_components(n, faces),
    )
    ball_sizes = balls.sizes
    reaches_boundary = _reaches_boundary(balls, faces, n)
    # weights
    stiffness = row_order = None
    if symmetric:
        indptr, cols, stiffness = symmetric_assemble(balls, params, mass)
        del balls
        vals = stiffness / mass[np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))]
    else:
        if method in _CORRECTION:
            kind = _CORRECTION[method]
            vals, row_order = corrected_assemble(balls, params, mass, vertices, vertex_normals(vertices, faces), kind)
            log_levels(row_order, kind)
        else:
            # in place: the distances become the values, no second 8 bytes per entry
            vals = assemble(balls, params, mass, overwrite=True)
        indptr, cols = balls.indptr, balls.indices
        del balls
    details = {
        "scale": params.scale,
        "geodesic": geodesic,
        "preset": options.preset if (options.t is None and options.beta is None) else None,
    }
    return RowWeights(
        indptr, cols, vals, params.r, ball_sizes, reaches_boundary, params.t, stiffness, row_order, details
    )
