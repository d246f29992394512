"""The parameter rules of the heat-kernel methods: kernel times t and truncation radii r.

- The paper's laws (Section 5): t_x = beta d_x^gamma with d_x the mean edge length at x,
  :data:`PRESETS` (eq. (20) regular, eq. (21) unstructured), applied in the length unit
  ``scale``; and the truncation radius of eq. (22).
- The moment-corrected methods (docs/beyond.md): half the law's t and r = 6 sqrt(t)
  (:data:`METHOD_RULES`).

All lengths are in mesh units; t in mesh units squared.
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..mesh.checks import as_numpy
from ..mesh.geometry import lumped_mass, mean_edge_lengths, one_ring_areas

__all__ = [
    "PRESETS",
    "METHOD_RULES",
    "OperatorParameters",
    "MethodRule",
    "kernel_times",
    "reference_length",
    "resolve_parameters",
    "truncation_radii",
]

log = logging.getLogger(__name__)

#: (beta, gamma) of t = beta * d**gamma fitted in Section 5: eq. (20) on three-directional
#: ("regular") meshes and eq. (21) on unstructured meshes, in the paper's units.
PRESETS: dict[str, tuple[float, float]] = {
    "regular": (0.2601, 1.7947),
    "unstructured": (0.0568, 0.9215),
}


@dataclass(frozen=True)
class MethodRule:
    """How a heat-kernel method derives its defaults from a law.

    Attributes
    ----------
    law_factor : multiplies the t of a law (a preset or beta/gamma; a given ``t`` is kept)
    radius_in_sqrt_t : r = this * sqrt(t) when ``r`` is not given; None for eq. (22)
    """

    law_factor: float = 1.0
    radius_in_sqrt_t: float | None = None


#: Parameter rule of each heat-kernel method. The corrected ones: half the law's t (the correction removes
#: the kernel's O(t) bias, so a smaller t no longer costs accuracy) and r = 6 sqrt(t), where the
#: Gaussian has fallen to e^-9 (docs/beyond.md).
METHOD_RULES: dict[str, MethodRule] = {
    "eq14": MethodRule(),
    "eq14-symmetric": MethodRule(),
    "eq14-quadratic": MethodRule(law_factor=0.5, radius_in_sqrt_t=6.0),
    "eq14-quartic": MethodRule(law_factor=0.5, radius_in_sqrt_t=6.0),
}


def reference_length(vertices: np.ndarray, faces: np.ndarray, ring_areas: np.ndarray | None = None) -> float:
    """The length unit of ``scale="auto"``: sqrt(A / (4 pi)), A the total surface area.

    It is the radius of the sphere with the same area. The presets were fitted on surfaces whose
    curvature radii are of order one (B0 = u^2 on the unit square has radius of curvature 1.4 at
    the fitting point); by the Willmore inequality a closed surface measured in this unit has an
    RMS mean curvature of at least one, so the presets see the conditions they were fitted in,
    and the unit is proportional to the mesh's size (scale covariance) but independent of its
    resolution (convergence). ``ring_areas`` (the A(p) of :func:`one_ring_areas`) saves recomputing
    them.
    """
    ring_areas = one_ring_areas(vertices, faces) if ring_areas is None else ring_areas
    return math.sqrt(float(ring_areas.sum()) / 3.0 / (4.0 * math.pi))


def kernel_times(d: np.ndarray, beta: float, gamma: float, scale: float) -> np.ndarray:
    """t = scale^2 * beta * (d / scale)^gamma: the preset applied to lengths measured in ``scale``."""
    return scale**2 * beta * (d / scale) ** gamma


def truncation_radii(
    vertices: np.ndarray,
    faces: np.ndarray,
    t: np.ndarray,
    eta: float,
    scale: float,
    rows: np.ndarray,
    mass: np.ndarray | None = None,
) -> np.ndarray:
    """r_x of eq. (22), r = sqrt(-4 t ln(4 pi t^2 eta / T_x)), for the vertices ``rows``.

    T_x = sqrt(sum_c (|c(x)| A(S) + ||c||_L1)^2) over the coordinates c, with the area and the L1
    norms by the same lumped quadrature as eq. (14). The bound behind eq. (22) holds for the
    coordinates measured from any origin, since only c(y) - c(x) enters the integral; we measure
    them from the area centroid, which makes r independent of where the mesh sits in space.
    Lengths are measured in ``scale`` (``t`` is given in mesh units), so that scaling the mesh
    scales r. Where the logarithm is not negative (tiny meshes, huge eta) r is floored at
    3 sqrt(t), the radius at which the Gaussian has fallen to e^(-9/4).
    """
    mass = (lumped_mass(vertices, faces) if mass is None else mass) / scale**2
    area = mass.sum()
    centroid = (mass[:, None] * vertices).sum(0) / area
    x = (vertices - centroid) / scale
    l1 = (mass[:, None] * np.abs(x)).sum(0)
    T = np.sqrt(((np.abs(x[rows]) * area + l1) ** 2).sum(1))
    ts = t[rows] / scale**2
    log_ratio = np.log(T / (4.0 * math.pi * ts**2 * eta))
    r = scale * np.sqrt(4.0 * ts * np.maximum(log_ratio, 0.0))
    floor = 3.0 * np.sqrt(t[rows])
    if (r < floor).any():
        log.warning(
            "eq. (22) gives r < 3 sqrt(t) at %d vertices (mesh too small for eta=%g): using 3 sqrt(t)",
            int((r < floor).sum()),
            eta,
        )
    return np.maximum(r, floor)


@dataclass
class OperatorParameters:
    """The resolved parameters of one build.

    Attributes
    ----------
    t : (V,) float64, kernel time t_x of every vertex (mesh units squared)
    r : (R,) float64, truncation radius of every built row (mesh units)
    rows : (R,) int64, the built rows
    scale : float, the length unit the presets were applied in
    beta, gamma : float or None, the law t = beta d^gamma when one was used
    """

    t: np.ndarray
    r: np.ndarray
    rows: np.ndarray
    scale: float
    beta: float | None
    gamma: float | None


def positive_per_vertex(value: Any, name: str, n: int) -> np.ndarray:
    """A positive scalar or (V,) array option as a (V,) float64 array; clear errors otherwise."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        arr = np.full(n, float(value))
    else:
        arr = as_numpy(value, name)
        if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise TypeError(f"`{name}` must be a positive number or a (V,) float array, got dtype {arr.dtype}")
        if arr.ndim == 0:
            arr = np.full(n, float(arr))
        elif arr.shape != (n,):
            raise ValueError(f"`{name}` should be a scalar or have shape (V,) = ({n},), got {tuple(arr.shape)}")
        arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        bad = np.flatnonzero(~(np.isfinite(arr) & (arr > 0)))
        raise ValueError(
            f"`{name}` must be positive and finite, got {arr[bad[0]]!r} at vertex {bad[0]} ({bad.size} bad value(s))"
        )
    return arr


def positive_scalar(value: Any, name: str) -> float:
    """A positive finite number option as a float; clear errors otherwise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"`{name}` must be a positive number, got {type(value).__name__} {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"`{name}` must be positive and finite, got {value!r}")
    return float(value)


def resolve_parameters(
    vertices: np.ndarray,
    faces: np.ndarray,
    rows: np.ndarray,
    *,
    preset: str = "unstructured",
    beta: float | None = None,
    gamma: float | None = None,
    t: Any = None,
    r: Any = None,
    eta: float = 1e-4,
    scale: Any = "auto",
    law_factor: float = 1.0,
    radius_in_sqrt_t: float | None = None,
    ring_areas: np.ndarray | None = None,
) -> OperatorParameters:
    """Turn the user's options into per-vertex t and per-row r (see :class:`LocalizedLBO`).

    ``law_factor`` multiplies the t of a law (preset or beta/gamma, not a given ``t``);
    ``radius_in_sqrt_t`` replaces eq. (22) by r = that * sqrt(t) when ``r`` is not given (the
    two fields of a :class:`MethodRule`). ``ring_areas``, the A(p) of :func:`one_ring_areas`,
    saves recomputing them.
    """
    n = vertices.shape[0]
    ring_areas = one_ring_areas(vertices, faces) if ring_areas is None else ring_areas
    if isinstance(scale, str):
        if scale != "auto":
            raise ValueError(f"`scale` must be 'auto' or a positive length, got {scale!r}")
        scale_value = reference_length(vertices, faces, ring_areas)
    else:
        scale_value = positive_scalar(scale, "scale")
    eta = positive_scalar(eta, "eta")
    if eta >= 1:
        raise ValueError(f"`eta` is the truncation error threshold of eq. (22) and must be < 1, got {eta!r}")

    if t is not None:
        if beta is not None or gamma is not None:
            raise ValueError("give either `t` or (`beta`, `gamma`), not both")
        t_arr = positive_per_vertex(t, "t", n)
        used_beta = used_gamma = None
    else:
        if (beta is None) != (gamma is None):
            raise ValueError(f"`beta` and `gamma` go together, got beta={beta!r}, gamma={gamma!r}")
        if beta is None:
            if not isinstance(preset, str) or preset not in PRESETS:
                raise ValueError(f"`preset` must be one of {tuple(PRESETS)}, got {preset!r}")
            used_beta, used_gamma = PRESETS[preset]
        else:
            used_beta, used_gamma = positive_scalar(beta, "beta"), positive_scalar(gamma, "gamma")
        t_arr = law_factor * kernel_times(mean_edge_lengths(vertices, faces), used_beta, used_gamma, scale_value)

    if r is not None:
        r_arr = positive_per_vertex(r, "r", n)[rows]
    elif radius_in_sqrt_t is not None:
        r_arr = radius_in_sqrt_t * np.sqrt(t_arr[rows])
    else:
        r_arr = truncation_radii(
            vertices, faces, t_arr, eta, scale_value, rows, lumped_mass(vertices, faces, ring_areas)
        )
    return OperatorParameters(t_arr, r_arr, rows, scale_value, used_beta, used_gamma)
