"""Mean curvature from the operator: Delta x = 2 H (eq. (4) of Li, Xu & Zhang 2015).

Sign convention, stated once for the library: Delta = div grad, so on a sphere of radius R
Delta x = -(2/R) n with n the outward normal. The mean curvature normal is **H** = (L x) / 2
and the signed mean curvature is H = s |**H**|, s the sign of -<**H**, n> with n the area-weighted
vertex normal of the faces' winding: a sphere with outward (counter-clockwise) faces has H = +1/R.
"""

from __future__ import annotations

from typing import Any

import torch

from .mesh.checks import check_mesh, check_orientation, mesh_arrays
from .mesh.geometry import vertex_normals
from .module import LocalizedLBO

__all__ = ["mean_curvature", "mean_curvature_normal"]


def _mesh_and_operator(vertices, faces, operator, options, *, oriented=False):
    v, f = check_mesh(*mesh_arrays(vertices, faces))
    if oriented:
        check_orientation(f)
    if operator is None:
        operator = LocalizedLBO(v, f, **options)
    elif options:
        raise ValueError(f"pass either `operator` or operator options, not both (got {sorted(options)})")
    elif operator.n_vertices != v.shape[0]:
        raise ValueError(f"`operator` was built for {operator.n_vertices} vertices, the mesh has {v.shape[0]}")
    return v, f, operator


def _curvature_normal(v, operator):
    x = torch.from_numpy(v).to(device=operator.values.device, dtype=torch.float64)
    return operator(x) / 2.0


def mean_curvature_normal(
    vertices: Any, faces: Any = None, *, operator: LocalizedLBO | None = None, **operator_options: Any
) -> torch.Tensor:
    """**H**(x) = (L x)(x) / 2 at every built row, shape (R, 3) (R = V without ``rows=``), float64.

    Parameters
    ----------
    vertices : (V, 3) float tensor or array
    faces : (F, 3) integer tensor or array
    operator : LocalizedLBO, optional
        A prebuilt operator of this mesh (then ``operator_options`` must be empty).
    **operator_options
        Options of :class:`LocalizedLBO` (``preset``, ``t``, ``rows``, ``geodesic``, ...).
    """
    v, _, operator = _mesh_and_operator(vertices, faces, operator, operator_options)
    return _curvature_normal(v, operator)


def mean_curvature(
    vertices: Any, faces: Any = None, *, operator: LocalizedLBO | None = None, **operator_options: Any
) -> torch.Tensor:
    """Signed mean curvature H = s |(L x)/2| at every built row, shape (R,), float64.

    The sign s is that of -<L x, n>, n the unit area-weighted vertex normal of the faces' winding
    (only its sign is taken from n, whose direction is less accurate than L x); with outward-oriented faces
    a sphere of radius R gets H = +1/R, a saddle about 0. Same arguments as
    :func:`mean_curvature_normal`. Raises ``ValueError`` on inconsistently oriented faces.
    """
    v, f, operator = _mesh_and_operator(vertices, faces, operator, operator_options, oriented=True)
    hn = _curvature_normal(v, operator)
    n = torch.from_numpy(vertex_normals(v, f)).to(hn.device)[operator.rows.to(hn.device)]
    # The vertex normal only gives the sign: its direction is first-order accurate on irregular
    # meshes, which would cap a fourth-order operator's H at ~h (1 - cos of its angle error).
    return torch.where((hn * n).sum(dim=1) > 0, -1.0, 1.0).to(hn.dtype) * hn.norm(dim=1)
