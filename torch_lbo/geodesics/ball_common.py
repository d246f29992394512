"""What the compiled ball kernels (:mod:`.dgpc`, :mod:`.windows`) share: argument checks, face
geometry, the expected ball size, and Numba's thread count."""

from __future__ import annotations

import numbers
import warnings

import numba
import numpy as np


def check_ball_inputs(vertices, faces, sources, radii):
    """(vertices (V, 3) float64, faces (F, 3) int64, sources (S,) int64, radii (S,) float64), checked.

    ``sources=None`` means every vertex; a scalar radius is broadcast. Raises ``ValueError``
    naming the argument, its shape or values.
    """
    vertices = np.asarray(vertices)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.issubdtype(vertices.dtype, np.number):
        raise ValueError(f"vertices must be a (V, 3) real array, got shape {vertices.shape} and dtype {vertices.dtype}")
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if not np.isfinite(vertices).all():
        raise ValueError(f"vertices (shape {vertices.shape}) contain NaN or inf")
    nv = vertices.shape[0]
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not (np.issubdtype(faces.dtype, np.integer) or faces.size == 0):
        raise ValueError(f"faces must be a (F, 3) integer array, got shape {faces.shape} and dtype {faces.dtype}")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= nv):
        raise ValueError(
            f"faces (shape {faces.shape}) index vertices outside 0..{nv - 1} (min {faces.min()}, max {faces.max()})"
        )
    if sources is None:
        sources = np.arange(nv, dtype=np.int64)
    sources = np.asarray(sources)
    if sources.ndim != 1 or not (np.issubdtype(sources.dtype, np.integer) or sources.size == 0):
        raise ValueError(f"sources must be a (S,) integer array, got shape {sources.shape} and dtype {sources.dtype}")
    sources = np.ascontiguousarray(sources, dtype=np.int64)
    if sources.size and (sources.min() < 0 or sources.max() >= nv):
        raise ValueError(
            f"sources (shape {sources.shape}) must index vertices 0..{nv - 1} "
            f"(min {sources.min()}, max {sources.max()})"
        )
    radii = np.asarray(radii)
    if not np.issubdtype(radii.dtype, np.number) or np.iscomplexobj(radii):
        raise ValueError(f"radii must be real, got dtype {radii.dtype}")
    if radii.ndim == 0:
        radii = np.full(sources.shape[0], float(radii))
    elif radii.shape != sources.shape:
        raise ValueError(f"radii must be a scalar or have the shape of sources {sources.shape}, got {radii.shape}")
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    if not (np.isfinite(radii).all() and (radii >= 0).all()):
        raise ValueError(f"radii (shape {radii.shape}) must be finite and >= 0")
    return vertices, faces, sources, radii


def face_geometry(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3) float64 length of the edge opposite each corner, (F,) float64 twice the area."""
    p = vertices[faces]
    face_len = np.stack([np.linalg.norm(p[:, (c + 2) % 3] - p[:, (c + 1) % 3], axis=1) for c in range(3)], axis=1)
    face_2a = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return np.ascontiguousarray(face_len), face_2a


def ball_capacity(vertices, face_2a, radius: float) -> int:
    """Expected vertices in a ball of this radius (flat-disc estimate), with margin."""
    area = 0.5 * float(face_2a.sum())
    per_vertex = area / max(len(vertices), 1)
    est = np.pi * radius**2 / per_vertex if per_vertex > 0 else len(vertices)
    return int(min(len(vertices), 1.5 * est + 32))


def worker_count(threads, fork_safe: bool) -> int:
    """The kernels' workers: ``threads`` checked (1..NUMBA_NUM_THREADS), Numba's count if None, 1
    when ``fork_safe``."""
    if threads is not None and (
        not isinstance(threads, numbers.Integral) or not 1 <= threads <= numba.config.NUMBA_NUM_THREADS
    ):
        raise ValueError(f"threads must be an integer in 1..{numba.config.NUMBA_NUM_THREADS}, got {threads!r}")
    if fork_safe:
        return 1
    return numba.get_num_threads() if threads is None else int(threads)


class ThreadCount:
    """Context: Numba's thread count set to ``threads`` (if given, and not ``fork_safe``: the forked
    path never touches the threading layer) and restored; Numba's performance warnings silenced
    (the row kernels are compiled with ``parallel=True`` for speed but have no parallel loop)."""

    def __init__(self, threads, fork_safe):
        self.threads = None if fork_safe else threads

    def __enter__(self):
        self.previous = numba.get_num_threads()
        self.warn = warnings.catch_warnings()
        self.warn.__enter__()
        warnings.simplefilter("ignore", numba.NumbaPerformanceWarning)
        if self.threads is not None:
            numba.set_num_threads(self.threads)
        return self

    def __exit__(self, *exc):
        if self.threads is not None:
            numba.set_num_threads(self.previous)
        self.warn.__exit__(*exc)
        return False
