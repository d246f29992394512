"""The compiled geodesic backends: ``"dgpc"`` (:mod:`.dgpc`) and ``"windows"`` (:mod:`.windows`)."""

from __future__ import annotations

import os

import numpy as np

from .backends import BallBackend, register_backend
from .dgpc import truncated_balls
from .windows import exact_truncated_balls

__all__ = ["DGPCBalls", "WindowBalls"]


class _CompiledBalls(BallBackend):
    """A backend whose kernel computes all rows at once over Numba threads.

    Tasks: the kernel already runs its rows over Numba threads (all cores), so :meth:`tasks`
    returns ONE task for all sources whatever ``workers`` is, and the runner runs a single task
    in this process without forking. Should it be run in a forked process anyway, :meth:`balls`
    notices (another pid) and uses the fork-safe serial kernel (Numba's OpenMP layer aborts
    forked children), as fast as one thread. Each row is computed by one thread from clean
    scratch either way, so the result is bitwise identical for any ``workers``.
    """

    @staticmethod
    def kernel(vertices, faces, sources, radii, *, fork_safe):
        raise NotImplementedError

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        super().__init__(vertices, faces, labels)
        self.pid = os.getpid()

    def tasks(self, sources: np.ndarray, radii: np.ndarray, workers: int) -> list[np.ndarray]:
        """One task for all sources (the kernel is multithreaded)."""
        return [np.arange(len(sources), dtype=np.int64)]

    def balls(self, sources: np.ndarray, radii: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        indptr, indices, distances = self.kernel(
            self.vertices, self.faces, sources, radii, fork_safe=os.getpid() != self.pid
        )
        cols = np.split(indices.astype(np.int64), indptr[1:-1])
        dist = np.split(distances, indptr[1:-1])
        return list(zip(cols, dist, strict=True))


@register_backend("dgpc")
class DGPCBalls(_CompiledBalls):
    """DGPC-style propagation (Melvær & Reimers 2012) on the whole mesh, compiled with Numba.

    Approximate geodesics, a small fraction of the mean edge length h off the exact ones on
    smooth meshes; the rows whose saddles may put it off by more than 0.002 h are recomputed
    exactly by window propagation (``exact_saddle_rows``, docs/geodesics-dgpc.md). Only moves
    across faces, so components never mix; boundaries and non-manifold edges are allowed.
    """

    desc = "DGPC geodesics"
    #: measured with eq. (14) on Table 1 cells (docs/geodesics-dgpc.md)
    converges_uncorrected = True
    kernel = staticmethod(truncated_balls)


@register_backend("windows")
class WindowBalls(_CompiledBalls):
    """Exact polyhedral geodesics by Chen-Han window propagation with ICH's filters, compiled.

    The distances of ``"exact"`` (MMP) to rounding, computed on the whole mesh without patches;
    faster than ``"exact"`` per row and slower than ``"dgpc"`` (docs/geodesics-dgpc.md).
    """

    desc = "exact window geodesics"
    converges_uncorrected = True
    kernel = staticmethod(exact_truncated_balls)
