"""torch_lbo: pointwise-convergent discrete Laplace-Beltrami operators on triangle meshes, for PyTorch.

The default operator is a local polynomial fit (GMLS) on surface neighbours; the paper's operator,
eq. (14) of X. Li, G. Xu, Y. J. Zhang, "Localized discrete Laplace-Beltrami operator over
triangular mesh", Computer Aided Geometric Design 39 (2015) 67-82, is ``method="eq14"``; every
method is a record of :data:`METHODS`.

Names are imported on first use (PEP 562), so that ``import torch_lbo.cli`` and
``torch-lbo --help`` do not pay for importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._version import __version__

# public name -> the module that defines it
_EXPORTS = {
    "METHODS": ".methods",
    "BuildOptions": ".methods",
    "OperatorTooLarge": ".memory",
    "PRESETS": ".eq14.parameters",
    "LoadedMesh": ".mesh.loading",
    "LocalizedLBO": ".module",
    "diffusion_operator": ".module",
    "load_mesh": ".mesh.loading",
    "localized_lbo": ".module",
    "mean_curvature": ".curvature",
    "TangentGradient": ".module",
    "tangent_gradient": ".module",
    "mean_curvature_normal": ".curvature",
}
_SUBMODULES = ("spectral",)

__all__ = [
    "METHODS",
    "PRESETS",
    "BuildOptions",
    "LoadedMesh",
    "LocalizedLBO",
    "OperatorTooLarge",
    "TangentGradient",
    "__version__",
    "diffusion_operator",
    "load_mesh",
    "localized_lbo",
    "mean_curvature",
    "mean_curvature_normal",
    "spectral",
    "tangent_gradient",
]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'torch_lbo' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
