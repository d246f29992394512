"""torch_lbo: a pointwise-convergent localized Laplace-Beltrami operator for PyTorch.

The operator is eq. (14) of X. Li, G. Xu, Y. J. Zhang, "Localized discrete Laplace-Beltrami
operator over triangular mesh", Computer Aided Geometric Design 39 (2015) 67-82.
"""

from . import spectral
from ._version import __version__
from .curvature import mean_curvature, mean_curvature_normal
from .mesh_io import LoadedMesh, load_mesh
from .module import LocalizedLBO, localized_lbo
from .parameters import PRESETS

__all__ = [
    "PRESETS",
    "LoadedMesh",
    "LocalizedLBO",
    "__version__",
    "load_mesh",
    "localized_lbo",
    "mean_curvature",
    "mean_curvature_normal",
    "spectral",
]
