"""Argument checks shared by the compiled ball kernels (:mod:`.dgpc`, :mod:`.windows`)."""

from __future__ import annotations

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
