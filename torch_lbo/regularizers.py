"""Smoothness losses built on an operator: Dirichlet energy and squared Laplacian.

For L ~ Delta (negative semi-definite) and the lumped mass M of the operator,

    dirichlet_energy(f)  = -<f, L f>_M  = -sum_x M_x f(x) (L f)(x)   ~  int |grad f|^2
    laplacian_energy(f)  =  <L f, L f>_M                            ~  int (Delta f)^2

summed over channels (and over the batch for (B, V, C) input unless ``reduction="none"``).
Both are differentiable in f. Compared with PyTorch3D's ``mesh_laplacian_smoothing`` (which
penalises |L x| of the *vertex positions* with a uniform or cotangent L and no mass), these act
on any vertex feature, use the convergent operator, and weight by area, so their value does not
depend on the resolution of the mesh. With ``rows=`` operators the sums run over the built rows.
"""

from __future__ import annotations

import torch

from .storage.operator import SparseOperator

__all__ = ["dirichlet_energy", "laplacian_energy"]


def _mass(operator: SparseOperator, f: torch.Tensor) -> torch.Tensor:
    mass = getattr(operator, "mass", None)
    if mass is None:
        raise TypeError(f"{type(operator).__name__} carries no `mass`: use a LocalizedLBO or CotanLaplacian")
    return mass.to(device=f.device, dtype=f.dtype)[operator.rows.to(f.device)]


def _rows_of(f: torch.Tensor, operator: SparseOperator) -> torch.Tensor:
    idx = operator.rows.to(f.device)
    return f.index_select(-2 if f.dim() >= 2 else 0, idx)


def _reduce(per_item: torch.Tensor, reduction: str) -> torch.Tensor:
    if reduction == "sum":
        return per_item.sum()
    if reduction == "mean":
        return per_item.mean()
    if reduction == "none":
        return per_item
    raise ValueError(f"`reduction` must be 'sum', 'mean' or 'none', got {reduction!r}")


def dirichlet_energy(f: torch.Tensor, operator: SparseOperator, reduction: str = "sum") -> torch.Tensor:
    """-<f, L f>_M for f of shape (V,), (V, C) or (B, V, C); per batch item with ``reduction="none"``.

    Needs an operator whose spectrum cannot grow (``operator.spectrum_bounded``: eq. (14), its
    symmetric variant, cotan); a consistent operator with negative weights is refused, since the
    energy would not be bounded below.
    """
    operator.check_bounded("dirichlet_energy")
    lf = operator(f)
    m = _mass(operator, f)
    fr = _rows_of(f, operator)
    if f.dim() == 1:
        return -(m * fr * lf).sum()
    per = -(m[:, None] * fr * lf).sum(dim=(-2, -1))
    return _reduce(per, reduction) if f.dim() == 3 else per


def laplacian_energy(f: torch.Tensor, operator: SparseOperator, reduction: str = "sum") -> torch.Tensor:
    """<L f, L f>_M for f of shape (V,), (V, C) or (B, V, C)."""
    lf = operator(f)
    m = _mass(operator, f)
    if f.dim() == 1:
        return (m * lf * lf).sum()
    per = (m[:, None] * lf * lf).sum(dim=(-2, -1))
    return _reduce(per, reduction) if f.dim() == 3 else per
