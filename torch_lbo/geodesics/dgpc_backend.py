"""The ``"dgpc"`` geodesic backend: compiled DGPC truncated balls (:mod:`torch_lbo.geodesics.dgpc`)."""

from __future__ import annotations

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

    Tasks: the kernel already runs its rows over Numba threads, so with one worker the whole
    build is ONE task (one call, all threads). With ``workers`` > 1 the runner forks that many
    processes: the sources are then split into ``workers`` contiguous tasks, each computed
    single-threaded in its process by the fork-safe serial kernel (Numba's OpenMP layer aborts
    forked children; that kernel is 1.8x slower per row, so ``workers=1`` is the fast choice).
    Each row is computed by one thread from clean scratch either way, so the result is bitwise
    identical for any ``workers``.
    """

    desc = "DGPC geodesics"
    #: measured with eq. (14) on Table 1 cells (docs/geodesics-dgpc.md)
    converges_uncorrected = True

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        super().__init__(vertices, faces, labels)
        self.fork_safe = False

    def tasks(self, sources: np.ndarray, radii: np.ndarray, workers: int) -> list[np.ndarray]:
        """One task (workers == 1) or ``workers`` contiguous tasks, each single-threaded."""
        n = len(sources)
        if workers <= 1:
            self.fork_safe = False
            return [np.arange(n, dtype=np.int64)]
        self.fork_safe = True
        bounds = np.linspace(0, n, workers + 1).astype(np.int64)
        return [np.arange(a, b, dtype=np.int64) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]

    def balls(self, sources: np.ndarray, radii: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        indptr, indices, distances = truncated_balls(self.vertices, self.faces, sources, radii,
                                                     fork_safe=self.fork_safe)
        cols = np.split(indices.astype(np.int64), indptr[1:-1])
        dist = np.split(distances, indptr[1:-1])
        return list(zip(cols, dist, strict=True))
