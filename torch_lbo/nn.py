"""Layers for mesh networks and batching of meshes of different sizes.

- :class:`LaplacianDiffusion`: learnable per-channel diffusion of vertex features, by one explicit
  sparse step f + t_c L f, or spectrally, Psi e^{-lambda t_c} Psi^T M f, when an eigenbasis is given.
- :class:`DiffusionBlock`: a DiffusionNet-style residual block (diffusion, then a per-vertex MLP on
  [f, diffused f]).
- :func:`pack_operators`, :func:`pack_features`, :func:`unpack_features`: a batch of meshes of
  different sizes as one block-diagonal operator over the concatenated vertices.

The operator (or basis) is an argument of ``forward``, not a parameter of the layer, so one layer
serves every mesh of a dataset.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import torch

from .methods import user_stacklevel
from .spectral import Eigenbasis, heat_diffusion
from .storage.operator import SparseOperator

__all__ = [
    "DiffusionBlock",
    "LaplacianDiffusion",
    "PackedOperator",
    "pack_features",
    "pack_operators",
    "unpack_features",
]


class LaplacianDiffusion(torch.nn.Module):
    """Per-channel diffusion with learnable times t_c >= 0.

    Parameters
    ----------
    channels : int, number of feature channels C
    init_time : float, initial t_c (in the operator's units: length^2)
    max_steps : int, the most explicit substeps one forward takes (below)

    Forward
    -------
    f : (V, C) or (B, V, C)
    operator : SparseOperator (R = V), for the explicit diffusion; give it a bounded spectrum
        (:func:`torch_lbo.diffusion_operator`)
    basis : Eigenbasis, for the spectral diffusion e^{t_c Delta} f (takes precedence); the
        high-order one of :func:`torch_lbo.spectral.eigs` ``(V, F, k=k)`` is the default choice

    Stability of the explicit path: the step is split into n = ceil(max_c t_c / h) substeps
    f <- f + (t_c / n) L f, with h = ``operator.stable_time`` (2 / max_x sum_y |L_xy|, so that each
    substep is non-expansive for every eigenvalue), n <= ``max_steps``. A time beyond
    ``max_steps * h`` is clamped there (its gradient then stops) with a one-time warning: long
    diffusions belong to the spectral path, whose cost does not grow with t.
    """

    def __init__(self, channels: int, init_time: float = 1e-3, max_steps: int = 32) -> None:
        super().__init__()
        if channels < 1:
            raise ValueError(f"`channels` must be >= 1, got {channels}")
        if not init_time > 0:
            raise ValueError(f"`init_time` must be positive, got {init_time}")
        if int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"`max_steps` must be an integer >= 1, got {max_steps!r}")
        self.max_steps = int(max_steps)
        self._warned = False
        # t = softplus(raw) keeps the time positive without clipping the gradient
        self.raw_time = torch.nn.Parameter(torch.full((channels,), float(np.log(np.expm1(init_time)))))

    def extra_repr(self) -> str:
        times = self.time.detach()
        return (
            f"channels={times.numel()}, time in [{float(times.min()):.3g}, {float(times.max()):.3g}], "
            f"max_steps={self.max_steps}"
        )

    @property
    def time(self) -> torch.Tensor:
        """(C,) the current diffusion times."""
        return torch.nn.functional.softplus(self.raw_time)

    def forward(
        self, f: torch.Tensor, operator: SparseOperator | None = None, basis: Eigenbasis | None = None
    ) -> torch.Tensor:
        t = self.time.to(f)
        if basis is not None:
            return heat_diffusion(f, basis.evals, basis.evecs, basis.mass, t)
        if operator is None:
            raise ValueError("pass an `operator` (explicit diffusion) or a `basis` (spectral diffusion)")
        operator.check_bounded("LaplacianDiffusion")
        h = operator.stable_time
        longest = float(t.detach().max())
        steps = max(1, min(self.max_steps, int(np.ceil(longest / h)) if np.isfinite(h) else 1))
        if longest > steps * h:
            if not self._warned:
                warnings.warn(
                    f"LaplacianDiffusion: time {longest:.3g} exceeds {self.max_steps} stable explicit steps "
                    f"of {h:.3g}; clamped (raise max_steps, or diffuse spectrally with basis=)",
                    RuntimeWarning,
                    stacklevel=user_stacklevel(),
                )
                self._warned = True
            t = t.clamp(max=steps * h)
        sub = t / steps
        for _ in range(steps):
            f = f + sub * operator(f)
        return f


class DiffusionBlock(torch.nn.Module):
    """DiffusionNet-style block: out = f + MLP([f, diffuse(f)]) per vertex.

    Parameters
    ----------
    channels : int, width C of the block (input and output)
    hidden : int, width of the MLP's hidden layer
    """

    def __init__(self, channels: int, hidden: int = 64, init_time: float = 1e-3, max_steps: int = 32) -> None:
        super().__init__()
        self.diffusion = LaplacianDiffusion(channels, init_time, max_steps)
        self.mlp = torch.nn.Sequential(
            torch.nn.Linear(2 * channels, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, channels)
        )

    def forward(self, f: torch.Tensor, operator: SparseOperator | None = None, basis: Eigenbasis | None = None):
        diffused = self.diffusion(f, operator, basis)
        return f + self.mlp(torch.cat([f, diffused], dim=-1))


class PackedOperator(SparseOperator):
    """Block-diagonal operator of several meshes over their concatenated vertices.

    Attributes
    ----------
    offsets : (B+1,) int64, vertex offsets: mesh i owns vertices offsets[i]:offsets[i+1]
    row_offsets : (B+1,) int64, the same for rows
    mass : (sum V,) lumped masses when every operator has one
    """

    def __init__(self, operators: Sequence[SparseOperator]) -> None:
        super().__init__()
        if len(operators) == 0:
            raise ValueError("`operators` is empty")
        idx, vals = [], []
        v_off = [0]
        r_off = [0]
        rows = []
        for op in operators:
            m = op.matrix.detach().cpu().coalesce()
            i, j = m.indices()
            idx.append(torch.stack([i + r_off[-1], j + v_off[-1]]))
            vals.append(m.values().double())
            rows.append(op.rows.cpu() + v_off[-1])
            r_off.append(r_off[-1] + m.shape[0])
            v_off.append(v_off[-1] + m.shape[1])
        matrix = torch.sparse_coo_tensor(
            torch.cat(idx, 1), torch.cat(vals), (r_off[-1], v_off[-1]), check_invariants=False
        ).coalesce()
        self._register_coo(matrix, torch.cat(rows).numpy(), v_off[-1])
        self.register_buffer("offsets", torch.tensor(v_off))
        self.register_buffer("row_offsets", torch.tensor(r_off))
        self._parts_bounded = all(op.spectrum_bounded for op in operators)
        if all(getattr(op, "mass", None) is not None for op in operators):
            self.register_buffer("mass", torch.cat([op.mass.detach().cpu().double() for op in operators]))

    def extra_repr(self) -> str:
        sizes = (self.offsets[1:] - self.offsets[:-1]).tolist()
        shown = ", ".join(map(str, sizes[:8])) + (", ..." if len(sizes) > 8 else "")
        return (
            f"meshes={len(sizes)} (vertices {shown}), {super().extra_repr()}, spectrum_bounded={self.spectrum_bounded}"
        )

    @property
    def spectrum_bounded(self) -> bool:
        """Bounded when every packed operator is (the blocks do not interact)."""
        return self._parts_bounded


def pack_operators(operators: Sequence[SparseOperator]) -> PackedOperator:
    """One block-diagonal operator for a batch of meshes (see :class:`PackedOperator`)."""
    return PackedOperator(operators)


def pack_features(features: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Concatenate per-mesh features (V_i, C) into (sum V_i, C); returns it and the offsets (B+1,)."""
    if len(features) == 0:
        raise ValueError("`features` is empty")
    sizes = [f.shape[0] for f in features]
    offsets = torch.tensor(np.concatenate([[0], np.cumsum(sizes)]), dtype=torch.int64)
    return torch.cat(list(features), dim=0), offsets


def unpack_features(packed: torch.Tensor, offsets: torch.Tensor) -> list[torch.Tensor]:
    """Split (sum V_i, C) back into the per-mesh (V_i, C) tensors (views, differentiable)."""
    sizes = (offsets[1:] - offsets[:-1]).tolist()
    return list(torch.split(packed, sizes, dim=0))
