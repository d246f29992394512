"""Test surfaces with exact curvature: F1-F6 of eq. (18) and the fitting surfaces B0-B2 of eq. (19).

They are height fields z = F(u, v). Their exact mean curvature normal comes from the first and
second derivatives of F, which are taken by torch autograd in float64 from the formula itself
(exact up to rounding, and no hand-derived expression to get wrong).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["FITTING_SURFACES", "SURFACES", "Surface"]


@dataclass(frozen=True)
class Surface:
    """A height field z = F(u, v) given as a torch expression."""

    name: str
    formula: str
    fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

    def height(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """F(u, v), same shape as u and v, float64."""
        with torch.no_grad():
            return self.fn(torch.as_tensor(u, dtype=torch.float64), torch.as_tensor(v, dtype=torch.float64)).numpy()

    def derivatives(self, u: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
        """F_u, F_v, F_uu, F_uv, F_vv at the points, by autograd (each of shape (N,))."""
        uu = torch.as_tensor(np.ravel(u), dtype=torch.float64).clone().requires_grad_(True)
        vv = torch.as_tensor(np.ravel(v), dtype=torch.float64).clone().requires_grad_(True)
        z = self.fn(uu, vv)
        fu, fv = torch.autograd.grad(z.sum(), (uu, vv), create_graph=True, allow_unused=True)
        zero = torch.zeros_like(uu)

        def grad(y):  # a first derivative that is constant in (u, v) has no graph: zero
            if y is None or not y.requires_grad:
                return None, None
            return torch.autograd.grad(y.sum(), (uu, vv), retain_graph=True, allow_unused=True)

        fuu, fuv = grad(fu)
        _, fvv = grad(fv)
        out = {"fu": fu, "fv": fv, "fuu": fuu, "fuv": fuv, "fvv": fvv}
        return {k: (zero if x is None else x).detach().numpy() for k, x in out.items()}

    def mean_curvature_normal(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Exact **H** = (Delta x) / 2 at the points, shape (N, 3).

        For a graph, **H** = h n with n = (-F_u, -F_v, 1) / W the upward normal,
        W = sqrt(1 + F_u^2 + F_v^2) and
        h = ((1 + F_v^2) F_uu - 2 F_u F_v F_uv + (1 + F_u^2) F_vv) / (2 W^3).
        """
        d = self.derivatives(u, v)
        w = np.sqrt(1.0 + d["fu"] ** 2 + d["fv"] ** 2)
        h = ((1 + d["fv"] ** 2) * d["fuu"] - 2 * d["fu"] * d["fv"] * d["fuv"] + (1 + d["fu"] ** 2) * d["fvv"]) / (
            2 * w**3
        )
        n = np.stack([-d["fu"], -d["fv"], np.ones_like(w)], axis=1) / w[:, None]
        return h[:, None] * n

    def abs_mean_curvature(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """|H| at the points, shape (N,)."""
        return np.linalg.norm(self.mean_curvature_normal(u, v), axis=1)


SURFACES: dict[str, Surface] = {
    s.name: s
    for s in [
        Surface("F1", "sqrt(18 - u^2 - v^2)", lambda u, v: torch.sqrt(18 - u**2 - v**2)),
        Surface("F2", "u^2 + v^2", lambda u, v: u**2 + v**2),
        Surface("F3", "tanh(9v - 9u)", lambda u, v: torch.tanh(9 * v - 9 * u)),
        Surface(
            "F4",
            "(1.25 + cos(5.4v)) / (6 + 6(3u - 1)^2)",
            lambda u, v: (1.25 + torch.cos(5.4 * v)) / (6 + 6 * (3 * u - 1) ** 2),
        ),
        Surface("F5", "exp(-81/16 (u^2 + v^2))", lambda u, v: torch.exp(-81.0 / 16.0 * (u**2 + v**2))),
        Surface("F6", "sin(5u) sin(5v)", lambda u, v: torch.sin(5 * u) * torch.sin(5 * v)),
    ]
}
"""The six test surfaces of eq. (18), over [-3, 3]^2."""

FITTING_SURFACES: dict[str, Surface] = {
    s.name: s
    for s in [
        Surface("B0", "u^2", lambda u, v: u**2 + 0 * v),
        Surface("B1", "(u + 1)(v + 1)", lambda u, v: (u + 1) * (v + 1)),
        Surface("B2", "v^2", lambda u, v: v**2 + 0 * u),
    ]
}
"""The fitting surfaces of eq. (19), over [0, 1]^2."""
