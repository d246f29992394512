"""Truncated distances d(p, x) <= r_x from a set of source vertices.

Backends (the registry :data:`BACKENDS`, one class each in :mod:`.backends`):

``"exact"``
    Exact polyhedral geodesics (MMP through pygeodesic) on a local patch per source: the
    backend that reproduces the paper's Table 1.
``"heat"``
    The heat method (Crane et al. 2013) through potpourri3d, one solve per colour of far-apart
    sources. A few percent short near the source: eq. (14) on it does not converge.
``"euclidean"``
    Chord length ||p - x|| by KD-tree.
``"dgpc"``
    Compiled DGPC-style propagation (Numba) on the whole mesh: approximate geodesics, a small
    fraction of an edge off the exact ones, one task for all sources (docs/geodesics-dgpc.md);
    rows whose saddles may put it off are recomputed exactly (``"windows"``).
``"windows"``
    Compiled exact window propagation (Chen & Han with Xin & Wang's filters) on the whole
    mesh: the distances of ``"exact"`` to rounding, without patches (:mod:`.windows`).

Every backend returns the ball of each source as one CSR row (:class:`TruncatedBalls`: source
included at distance 0, columns sorted) and never crosses between connected components.
"""

from __future__ import annotations

import logging

import numpy as np

from ..mesh.geometry import vertex_components
from .backends import BACKENDS, BallBackend, register_backend
from .balls import TruncatedBalls
from .colouring import colour_sources
from .dgpc import geodesic_distance_matrix
from .dgpc_backend import DGPCBalls, WindowBalls
from .parallel import all_balls, default_workers, worker_count
from .windows import exact_geodesic_matrix

__all__ = [
    "BACKENDS",
    "BallBackend",
    "DGPCBalls",
    "TruncatedBalls",
    "WindowBalls",
    "colour_sources",
    "default_workers",
    "exact_geodesic_matrix",
    "geodesic_distance_matrix",
    "register_backend",
    "truncated_distances",
]

log = logging.getLogger(__name__)


def truncated_distances(
    vertices: np.ndarray,
    faces: np.ndarray,
    sources: np.ndarray,
    radii: np.ndarray,
    geodesic: str = "exact",
    *,
    progress: bool | None = None,
    workers: int | None = None,
    distance_dtype: type = np.float64,
    labels: np.ndarray | None = None,
) -> TruncatedBalls:
    """Distances from each source to every vertex within its radius.

    Parameters
    ----------
    vertices : (V, 3) float64 ndarray
    faces : (F, 3) int64 ndarray
    sources : (S,) int64 ndarray of vertex indices
    radii : (S,) float64 ndarray, truncation radius r of each source (units of ``vertices``)
    geodesic : str, a name of :data:`BACKENDS` (the ``geodesic=`` option of the build)
    progress : bool or None
        tqdm bar: True always, False never, None for builds of at least 2,000 sources.
    workers : int or None
        Worker processes (forked, so the mesh is shared, not copied); None uses every core
        this process may use. The result does not depend on it, bit for bit.
    distance_dtype : numpy float dtype
        dtype of the stored distances (computed in float64 either way); float32 halves their
        memory for a float32 operator.
    labels : (V,) int64, optional
        Connected component of every vertex, when the caller has it already.

    Returns
    -------
    TruncatedBalls
        One CSR row per source.
    """
    if geodesic not in BACKENDS:
        raise ValueError(f"`geodesic` must be one of {tuple(BACKENDS)}, got {geodesic!r}")
    workers = worker_count(workers)
    if labels is None:
        labels = vertex_components(vertices.shape[0], faces)
    log.debug("truncated distances: %d sources, backend %s, %d workers", len(sources), geodesic, workers)
    backend = BACKENDS[geodesic](vertices, faces, labels)
    sources, radii = np.asarray(sources, dtype=np.int64), np.asarray(radii, dtype=np.float64)
    return all_balls(backend, sources, radii, workers, progress, np.dtype(distance_dtype).type)
