"""The ``"dgpc"`` geodesic backend: compiled DGPC truncated balls (:mod:`torch_lbo.geodesics.dgpc`)."""

from __future__ import annotations

import os

import numpy as np

from .backends import BallBackend, register_backend
from .dgpc import truncated_balls

__all__ = ["DGPCBalls"]


@register_backend("dgpc")
class DGPCBalls(BallBackend):
    """DGPC-style propagation (Melvær & Reimers 2012) on the whole mesh, compiled with Numba.

    Approximate geodesics, a small fraction of the mean edge length h off the exact ones on
    smooth meshes (docs/geodesics-dgpc.md). Only moves across faces, so components never mix;
    boundaries and non-manifold edges are allowed.

    Tasks: the kernel already runs its rows over Numba threads (all cores), so :meth:`tasks`
    returns ONE task for all sources whatever ``workers`` is, and the runner runs a single task
    in this process without forking. Should it be run in a forked process anyway, :meth:`balls`
    notices (another pid) and uses the fork-safe serial kernel (Numba's OpenMP layer aborts
    forked children), as fast as one thread. Each row is computed by one thread from clean
    scratch either way, so the result is bitwise identical for any ``workers``.
    """

    desc = "DGPC geodesics"
    #: measured with eq. (14) on Table 1 cells (docs/geodesics-dgpc.md)
    converges_uncorrected = True

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        super().__init__(vertices, faces, labels)
        self.pid = os.getpid()

    def tasks(self, sources: np.ndarray, radii: np.ndarray, workers: int) -> list[np.ndarray]:
        """One task for all sources (the kernel is multithreaded)."""
        return [np.arange(len(sources), dtype=np.int64)]

    def balls(self, sources: np.ndarray, radii: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        indptr, indices, distances = truncated_balls(
            self.vertices, self.faces, sources, radii, fork_safe=os.getpid() != self.pid
        )
        cols = np.split(indices.astype(np.int64), indptr[1:-1])
        dist = np.split(distances, indptr[1:-1])
        return list(zip(cols, dist, strict=True))
