"""Running a backend's tasks sequentially or over forked worker processes."""

from __future__ import annotations

import multiprocessing as mp
import numbers
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from ..progress import progress_bar
from .backends import BallBackend
from .balls import Chunk, TruncatedBalls, pack, pack_chunk

__all__ = ["all_balls", "default_workers", "worker_count"]

# Fewer sources than this are not worth starting worker processes for.
_PARALLEL_MIN_SOURCES = 400


def default_workers() -> int:
    """Number of CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def worker_count(workers: int | None) -> int:
    """``workers`` checked (an integer >= 1), or every core this process may use for None."""
    if workers is None:
        return default_workers()
    if isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1:
        raise ValueError(f"`workers` must be an integer >= 1 or None (every core), got {workers!r}")
    return int(workers)


class _ForkedBackend:
    """The backend of the running parallel build, inherited by forked workers.

    Never pickled (the heat solver cannot be, and copying the mesh per task would cost more than
    the work): the pool is forked after it is set, and it is cleared when the pool is done.
    """

    backend: BallBackend | None = None


def _task(backend: BallBackend, positions: np.ndarray, src: np.ndarray, rad: np.ndarray, distance_dtype: type) -> Chunk:
    return pack_chunk(positions, backend.balls(src, rad), distance_dtype)


def _worker_task(positions: np.ndarray, src: np.ndarray, rad: np.ndarray, distance_dtype: type) -> Chunk:
    return _task(_ForkedBackend.backend, positions, src, rad, distance_dtype)


def all_balls(
    backend: BallBackend,
    sources: np.ndarray,
    radii: np.ndarray,
    workers: int,
    progress: bool | None,
    distance_dtype: type,
) -> TruncatedBalls:
    """The balls of every source, in source order, sequentially or over forked worker processes.

    The work is split into the backend's tasks; each ball is computed by the same code from the
    same inputs whatever the split, so the result is bitwise identical for any number of workers.
    Balls travel and wait packed per task (12 bytes per entry), never as per-row arrays.
    Ctrl-C (or a failed task) cancels the queued work.
    """
    n = len(sources)
    parallel = workers > 1 and n >= _PARALLEL_MIN_SOURCES and "fork" in mp.get_all_start_methods()
    tasks = backend.tasks(sources, radii, workers if parallel else 1)
    # one task (a backend that parallelises inside, e.g. "dgpc"): no pool, run it here
    parallel = parallel and len(tasks) > 1
    chunks: list = [None] * len(tasks)
    with progress_bar(n, backend.desc, progress) as bar:
        if not parallel:
            for k, pos in enumerate(tasks):
                chunks[k] = _task(backend, pos, sources[pos], radii[pos], distance_dtype)
                bar.update(len(pos))
            return pack(chunks, n)
        _ForkedBackend.backend = backend
        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"))
        try:
            futures = {
                pool.submit(_worker_task, pos, sources[pos], radii[pos], distance_dtype): k
                for k, pos in enumerate(tasks)
            }
            for fut in as_completed(futures):
                chunk = fut.result()
                chunks[futures.pop(fut)] = chunk
                bar.update(len(chunk[0]))
        except BaseException:
            # Ctrl-C or a failed chunk: drop the queued work and do not wait for the running one.
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            _ForkedBackend.backend = None
        pool.shutdown(wait=True)
    return pack(chunks, n)
