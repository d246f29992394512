"""The build stage of the local-fit (GMLS) operator: rows in fixed chunks, over forked workers.

Rows are split into chunks of :data:`CHUNK_ROWS` consecutive rows whatever the number of
workers, and each chunk is computed by :func:`torch_lbo.fit.rows.fit_operator` from the same
inputs, so the operator is bitwise identical for any ``workers``.
"""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ..geodesics import worker_count
from ..progress import progress_bar
from .rows import SurfaceGraph, fit_operator

__all__ = ["CHUNK_ROWS", "fit_rows"]

#: Rows per unit of work (one fit_operator call; its own blocks are of the same size).
CHUNK_ROWS = 4096


class _Mesh:
    """The mesh of the running parallel build, inherited by forked workers (never pickled)."""

    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    graph: SurfaceGraph | None = None


def _chunk(rows: np.ndarray, order: int, curvature_scale: float = 1.0):
    return fit_operator(
        _Mesh.vertices,
        _Mesh.faces,
        rows,
        order=order,
        block=CHUNK_ROWS,
        graph=_Mesh.graph,
        stencil_info=True,
        reasons=True,
        curvature_scale=curvature_scale,
    )


def fit_rows(
    vertices: np.ndarray,
    faces: np.ndarray,
    rows: np.ndarray,
    order: int,
    workers: int | None,
    progress: bool | None,
    graph: SurfaceGraph | None = None,
    curvature_scale: float = 1.0,
) -> tuple[np.ndarray, ...]:
    """(indptr, indices int32, values float64, level int8, radius float64, reaches_boundary bool,
    reason int8 (:mod:`torch_lbo.fit.reasons`)) of the given rows, in their order; ``graph`` the
    mesh's SurfaceGraph if already built; ``curvature_scale`` as :func:`fit_operator`'s (0: the rows
    that end at order 2 are not refitted at the surface's curvature scale)."""
    workers = worker_count(workers)
    chunks = [rows[a : a + CHUNK_ROWS] for a in range(0, len(rows), CHUNK_ROWS)]
    parallel = workers > 1 and len(chunks) > 1 and "fork" in mp.get_all_start_methods()
    parts = []
    _Mesh.vertices, _Mesh.faces = vertices, faces
    # the O(V) per-mesh arrays once, not per chunk
    _Mesh.graph = SurfaceGraph(vertices, faces) if graph is None else graph
    try:
        with progress_bar(len(rows), "local fit", progress) as bar:
            if parallel:
                # one row here first: the compiled kernels are loaded once, before the fork, not per worker
                fit_operator(vertices, faces, rows[:1], order=order, graph=_Mesh.graph)
                with ProcessPoolExecutor(min(workers, len(chunks)), mp_context=mp.get_context("fork")) as pool:
                    jobs = pool.map(_chunk, chunks, [order] * len(chunks), [curvature_scale] * len(chunks))
                    for chunk, part in zip(chunks, jobs, strict=True):
                        parts.append(part)
                        bar.update(len(chunk))
            else:
                for chunk in chunks:
                    parts.append(_chunk(chunk, order, curvature_scale))
                    bar.update(len(chunk))
    finally:
        _Mesh.vertices = _Mesh.faces = _Mesh.graph = None
    if not parts:
        return (
            np.zeros(1, np.int64),
            np.zeros(0, np.int32),
            np.zeros(0),
            np.zeros(0, np.int8),
            np.zeros(0),
            np.zeros(0, bool),
            np.zeros(0, np.int8),
        )
    sizes = np.concatenate([np.diff(p[0]) for p in parts])
    indptr = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum(sizes, out=indptr[1:])
    indices = np.concatenate([p[1] for p in parts])
    values = np.concatenate([p[2] for p in parts])
    level, radius, reaches, reason = (np.concatenate([p[i] for p in parts]) for i in (3, 4, 5, 6))
    return indptr, indices, values, level, radius, reaches, reason
