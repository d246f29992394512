"""Truncated distances d(p, x) <= r_x from a set of source vertices, for three backends.

``"exact"``
    Exact polyhedral geodesics (Mitchell-Mount-Papadimitriou, Surazhsky et al. 2005, through
    the `pygeodesic` wrapper of Kirsanov's C++ code), propagated only up to r_x on a local patch
    around each source. This is the backend that reproduces the paper's Table 1 and the default.
``"heat"``
    The heat method (Crane et al. 2013) through potpourri3d, one solve per colour of sources
    whose balls are far apart (one factorization for the whole build). Its distances are a few percent too
    short near the source at every resolution, so the operator built on them does not converge
    (see docs/geodesics.md); kept for comparison.
``"euclidean"``
    Chord length ||p - x|| (the choice of Belkin et al. 2008), by KD-tree.

Every backend returns the ball of each source as one CSR row (source included, at distance 0),
and never crosses between connected components, even when they touch in space.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from .geometry import unique_edges, vertex_components
from .memory import release_freed_memory

__all__ = ["BACKENDS", "TruncatedBalls", "colour_sources", "default_workers", "truncated_distances"]

log = logging.getLogger(__name__)

BACKENDS = ("exact", "heat", "euclidean")

# Builds with fewer sources finish in well under a couple of seconds: no progress bar for them.
_PROGRESS_MIN_SOURCES = 2000


@dataclass
class TruncatedBalls:
    """The balls V_r(x) of a set of sources, in CSR layout (12 bytes per entry).

    Attributes
    ----------
    indptr : (S+1,) int64
        Row ``i`` (source ``sources[i]``) owns ``indices[indptr[i]:indptr[i+1]]``.
    indices : (nnz,) int32
        Vertex indices p of the ball, sorted within each row; the source itself is included.
        int32 (meshes have fewer than 2**31 vertices): it becomes the operator's CSR column array.
    distances : (nnz,) float64 (or float32 when asked for)
        d(p, x), in the units of the vertices.
    """

    indptr: np.ndarray
    indices: np.ndarray
    distances: np.ndarray

    @property
    def sizes(self) -> np.ndarray:
        """Number of vertices in each ball, shape (S,)."""
        return np.diff(self.indptr)

    def row_index(self) -> np.ndarray:
        """Position of each entry's row, shape (nnz,) int64 (8 bytes per entry: use sparingly)."""
        return np.repeat(np.arange(len(self.indptr) - 1, dtype=np.int64), self.sizes)


# Bytes of chunks copied and dropped between two returns of freed heap memory to the system.
_TRIM_BYTES = 8 << 20

# The balls of a set of sources packed together: (positions (k,) int64 of the sources in the
# build's order, sizes (k,) int64, indices int32, distances).
_Chunk = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _pack_chunk(positions: np.ndarray, balls: list[tuple[np.ndarray, np.ndarray]],
                distance_dtype: type = np.float64) -> _Chunk:
    sizes = np.array([len(c) for c, _ in balls], dtype=np.int64)
    if not balls:
        return positions, sizes, np.zeros(0, np.int32), np.zeros(0, distance_dtype)
    indices = np.concatenate([c for c, _ in balls]).astype(np.int32, copy=False)
    distances = np.concatenate([d for _, d in balls]).astype(distance_dtype, copy=False)
    return positions, sizes, indices, distances


def _pack(chunks: list[_Chunk], n_sources: int) -> TruncatedBalls:
    """Scatter chunks into one CSR in source order, freeing each chunk once copied.

    The output is allocated once at its final size and every chunk is dropped from ``chunks`` as
    soon as it is copied, so the peak is the final arrays plus one chunk, not twice the final.
    """
    sizes = np.zeros(n_sources, dtype=np.int64)
    for pos, size, _, _ in chunks:
        sizes[pos] = size
    indptr = np.zeros(n_sources + 1, dtype=np.int64)
    np.cumsum(sizes, out=indptr[1:])
    nnz = int(indptr[-1])
    indices = np.empty(nnz, dtype=np.int32)
    distances = np.empty(nnz, dtype=chunks[0][3].dtype if chunks else np.float64)
    freed = 0
    for i in range(len(chunks)):
        pos, _, idx, dist = chunks[i]
        if len(pos) and np.all(np.diff(pos) == 1):  # consecutive rows: one slice
            lo, hi = indptr[pos[0]], indptr[pos[-1] + 1]
            indices[lo:hi], distances[lo:hi] = idx, dist
        else:
            dest = _csr_gather(indptr, pos)
            indices[dest], distances[dest] = idx, dist
        freed += idx.nbytes + dist.nbytes
        chunks[i] = idx = dist = None  # type: ignore[call-overload]
        if freed > _TRIM_BYTES:
            # Chunks are small enough for malloc's heap, whose freed pages stay resident; hand
            # them back so that the copy does not hold both the chunks and the final arrays.
            release_freed_memory()
            freed = 0
    release_freed_memory()
    return TruncatedBalls(indptr, indices, distances)


def _keep_sorted(cols: np.ndarray, d: np.ndarray, radius: float, source: int) -> tuple[np.ndarray, np.ndarray]:
    keep = d <= radius
    cols, d = cols[keep], d[keep]
    order = np.argsort(cols, kind="stable")
    cols, d = cols[order], d[order]
    # The source is at distance exactly 0 whatever rounding the backend did.
    d = np.where(cols == source, 0.0, d)
    return cols, d


def _csr_gather(indptr: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Positions of the entries of the given CSR rows, concatenated (vectorised slicing)."""
    starts = indptr[rows]
    lengths = indptr[rows + 1] - starts
    offsets = np.repeat(starts - np.cumsum(lengths) + lengths, lengths)
    return offsets + np.arange(lengths.sum())


def _progress(total: int, desc: str, progress: bool | None):
    disable = (total < _PROGRESS_MIN_SOURCES) if progress is None else not progress
    return tqdm(total=total, desc=desc, unit="vertex", disable=disable, leave=False)


def _relabel_patch(patch_faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The patch's global vertex indices (sorted) and its faces relabelled 0..P-1.

    Parts of the patch not connected to the source are kept: their vertices are simply not
    reached (distance inf). Filtering them out first cost a third of the build (a scipy
    connected-components call per row) for no change in the result.
    """
    pverts, local = np.unique(patch_faces, return_inverse=True)
    return pverts, local.reshape(-1, 3)


def _exact_on_patch(pv: np.ndarray, pf: np.ndarray, source: int, targets: np.ndarray) -> np.ndarray:
    """Exact distances from ``source`` to ``targets`` on one patch; inf where not reached."""
    import pygeodesic.geodesic as pg

    alg = pg.PyGeodesicAlgorithmExact(pv, pf)
    try:
        # Propagating over the whole (small) patch is faster than with stop targets (0.33 ms
        # against 0.52 ms on a 94-vertex patch): pygeodesic checks its stop list at every step.
        d, _ = alg.geodesicDistances(np.array([source], dtype=np.int32), None)
        if d is not None:
            d = d[targets]
    except OverflowError:
        # pygeodesic leaves the best-source index of an unreached target uninitialised, and its
        # int32 output overflows on it at random: redo this patch with libigl's binding of the
        # same algorithm, which marks unreached targets with distance 0.
        import igl

        d = igl.exact_geodesic(pv, pf, np.array([source], dtype=np.int64), np.zeros(0, np.int64),
                               targets.astype(np.int64), np.zeros(0, np.int64))
        d = np.where((np.asarray(d) == 0) & (targets != source), np.inf, d)
    if d is None:  # pygeodesic prints its errors instead of raising them
        raise RuntimeError("pygeodesic failed on a geodesic patch")
    return np.asarray(d, dtype=np.float64)


def _max_edge(vertices: np.ndarray, faces: np.ndarray) -> float:
    e = unique_edges(faces)
    return float(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1).max())


class _ExactBalls:
    """Exact truncated balls, one local patch per source (see the module docstring)."""

    desc = "exact geodesics"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        self.vertices, self.faces, self.labels = vertices, faces, labels
        self.tree = cKDTree(vertices)
        # A shortest path of length <= r stays inside the Euclidean ball of radius r around the
        # source: the faces it crosses meet that ball, and all their vertices lie within
        # r + (longest edge). Those faces give the same distances as the whole mesh for every
        # vertex of the ball.
        self.margin = _max_edge(vertices, faces)
        # Bounding sphere of every face: a face can only carry a path of length <= r if it meets
        # the Euclidean ball of radius r, i.e. if |centre - x| - radius <= r.
        corners = vertices[faces]
        self.face_centre = corners.mean(axis=1)
        self.face_radius = np.linalg.norm(corners - self.face_centre[:, None], axis=2).max(axis=1)
        n = vertices.shape[0]
        # vertex -> incident faces, as CSR, to collect a patch's faces without scanning all faces
        self.vf_face = np.argsort(faces.ravel(), kind="stable") // 3
        self.vf_ptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(faces.ravel(), minlength=n), out=self.vf_ptr[1:])

    def ball(self, s: int, r: float) -> tuple[np.ndarray, np.ndarray]:
        v, faces = self.vertices, self.faces
        cand = np.asarray(self.tree.query_ball_point(v[s], r + self.margin), dtype=np.int64)
        cand = cand[self.labels[cand] == self.labels[s]]
        pf = np.unique(self.vf_face[_csr_gather(self.vf_ptr, cand)])
        reach = np.linalg.norm(self.face_centre[pf] - v[s], axis=1) - self.face_radius[pf]
        pf = pf[reach <= r]
        pverts, pfaces = _relabel_patch(faces[pf])
        # Only vertices within Euclidean distance r can be within geodesic distance r.
        near = np.linalg.norm(v[pverts] - v[s], axis=1) <= r
        d = np.full(len(pverts), np.inf)
        d[near] = _exact_on_patch(v[pverts], pfaces, int(np.searchsorted(pverts, s)), np.flatnonzero(near))
        return _keep_sorted(pverts, d, r, s)


# Heat-method balls are gathered among the vertices within this many r (plus an edge) in space:
# heat distances run a few percent short, never 20%.
_HEAT_REACH = 1.25


# Cells per separation in :func:`colour_sources`: the neighbour search is done per cell, once
# for all the points of the cell.
_CELLS_PER_SEPARATION = 4


def colour_sources(points: np.ndarray, separation: float) -> np.ndarray:
    """Greedy colouring: two points of one colour are farther apart than ``separation``.

    Points are visited cell by cell (cubic cells of side separation / 4); the candidates of a
    cell (the points of the cells that can hold a point closer than ``separation``) are gathered
    once for all its points, and each point takes the smallest colour that no already coloured
    candidate within ``separation`` has.

    Parameters
    ----------
    points : (S, 3) float64
    separation : float, the distance two points of one colour must exceed

    Returns
    -------
    (S,) int64 colour of every point, 0..C-1 (deterministic)
    """
    n = len(points)
    colours = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return colours
    side = separation / _CELLS_PER_SEPARATION
    cell_of = np.floor((points - points.min(0)) / side).astype(np.int64)
    cells, point_cell = np.unique(cell_of, axis=0, return_inverse=True)
    point_cell = point_cell.ravel()
    members = np.argsort(point_cell, kind="stable")  # points grouped by cell, CSR
    cell_ptr = np.zeros(len(cells) + 1, dtype=np.int64)
    np.cumsum(np.bincount(point_cell, minlength=len(cells)), out=cell_ptr[1:])
    centres = (cells + 0.5) * side
    # Points of cells whose centres are farther apart than separation + sqrt(3) side are farther
    # apart than separation.
    neighbours = cKDTree(centres).query_ball_point(centres, separation + np.sqrt(3.0) * side)
    taken = np.zeros(n + 1, dtype=bool)  # scratch: colours used by a point's neighbours
    for c, nb in enumerate(neighbours):
        cand = members[_csr_gather(cell_ptr, np.asarray(nb, dtype=np.int64))]
        for i in members[cell_ptr[c] : cell_ptr[c + 1]]:
            near = cand[colours[cand] >= 0]
            near = near[np.einsum("ij,ij->i", points[near] - points[i], points[near] - points[i]) <= separation**2]
            used = colours[near]
            taken[used] = True
            colours[i] = int(np.argmin(taken))
            taken[used] = False
    return colours


class _HeatBalls:
    """potpourri3d's heat method, many sources per solve (one factorization for the whole build).

    Sources are coloured so that two of one colour are more than 2.5 r (plus two edges) apart:
    their balls are then disjoint and, within each ball, the multi-source distance is the
    distance to that ball's own source. One ``compute_distance_multisource`` per colour replaces
    one solve per source; each ball is shifted so that its source is at 0, as a single-source
    solve is.
    """

    desc = "heat-method geodesics"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        import potpourri3d as pp3d

        self.solver = pp3d.MeshHeatMethodDistanceSolver(vertices, faces)
        self.vertices, self.labels = vertices, labels
        self.tree = cKDTree(vertices)
        self.margin = _max_edge(vertices, faces)

    def tasks(self, sources: np.ndarray, radii: np.ndarray, workers: int) -> list[np.ndarray]:
        """One task per colour (positions into ``sources``)."""
        colours = colour_sources(self.vertices[sources], 2 * _HEAT_REACH * float(radii.max()) + 2 * self.margin)
        order = np.argsort(colours, kind="stable")
        bounds = np.flatnonzero(np.diff(colours[order])) + 1
        log.debug("heat method: %d sources in %d colours", len(sources), len(bounds) + 1)
        return [t for t in np.split(order, bounds) if len(t)]

    def balls(self, sources: np.ndarray, radii: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        d = np.asarray(self.solver.compute_distance_multisource(sources.tolist()), dtype=np.float64)
        v, out = self.vertices, []
        for s, r in zip(sources.tolist(), radii.tolist()):
            cand = np.asarray(self.tree.query_ball_point(v[s], _HEAT_REACH * r + self.margin), dtype=np.int64)
            cand = cand[self.labels[cand] == self.labels[s]]
            out.append(_keep_sorted(cand, d[cand] - d[s], r, s))
        return out


class _EuclideanBalls:
    """Chord-length balls from a KD-tree."""

    desc = "euclidean balls"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        self.vertices, self.labels = vertices, labels
        self.tree = cKDTree(vertices)

    def ball(self, s: int, r: float) -> tuple[np.ndarray, np.ndarray]:
        c = np.asarray(self.tree.query_ball_point(self.vertices[s], r), dtype=np.int64)
        c = c[self.labels[c] == self.labels[s]]
        d = np.linalg.norm(self.vertices[c] - self.vertices[s], axis=1)
        return _keep_sorted(c, d, r, s)


_IMPLEMENTATIONS = {"exact": _ExactBalls, "heat": _HeatBalls, "euclidean": _EuclideanBalls}

# Fewer sources than this are not worth starting worker processes for.
_PARALLEL_MIN_SOURCES = 400

# The ball builder of the current parallel build, inherited by forked workers (never pickled:
# the heat solver cannot be, and copying the mesh per task would cost more than the work).
_WORKER_BALLS = None


def _contiguous_tasks(n: int, workers: int) -> list[np.ndarray]:
    # Many tasks per worker keep every worker busy to the end; the cap bounds one chunk's memory.
    size = max(16, min(1024, n // (workers * 16))) if workers > 1 else 256
    return [np.arange(a, min(a + size, n), dtype=np.int64) for a in range(0, n, size)]


def _task_balls(builder, positions: np.ndarray, src: np.ndarray, rad: np.ndarray,
                distance_dtype: type, bar=None) -> _Chunk:
    """The balls of the sources ``src`` (at ``positions`` in the build): per source through
    ``ball``, or by the builder's own batched ``balls`` (the heat backend solves a whole colour of
    sources at once)."""
    if hasattr(builder, "balls"):
        balls = builder.balls(src, rad)
        if bar is not None:
            bar.update(len(src))
    else:
        balls = []
        for s, r in zip(src.tolist(), rad.tolist()):
            balls.append(builder.ball(s, r))
            if bar is not None:
                bar.update(1)
    return _pack_chunk(positions, balls, distance_dtype)


def _worker_task(positions: np.ndarray, src: np.ndarray, rad: np.ndarray, distance_dtype: type) -> _Chunk:
    return _task_balls(_WORKER_BALLS, positions, src, rad, distance_dtype)


def _all_balls(builder, sources: np.ndarray, radii: np.ndarray, workers: int, progress: bool | None,
               distance_dtype: type) -> TruncatedBalls:
    """The balls of every source, in source order, sequentially or over forked worker processes.

    The work is split into tasks (consecutive sources, or the builder's own groups); each ball
    is computed by the same code from the same inputs whatever the split, so the result is
    bitwise identical for any number of workers. Balls travel and wait packed per task
    (12 bytes per entry), never as per-row arrays.
    """
    global _WORKER_BALLS
    n = len(sources)
    parallel = workers > 1 and n >= _PARALLEL_MIN_SOURCES and "fork" in mp.get_all_start_methods()
    plan = getattr(builder, "tasks", None)
    tasks = plan(sources, radii, workers if parallel else 1) if plan else _contiguous_tasks(n, workers if parallel else 1)
    chunks: list = [None] * len(tasks)
    with _progress(n, builder.desc, progress) as bar:
        if not parallel:
            for k, pos in enumerate(tasks):
                chunks[k] = _task_balls(builder, pos, sources[pos], radii[pos], distance_dtype, bar)
            return _pack(chunks, n)
        _WORKER_BALLS = builder
        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"))
        try:
            futures = {pool.submit(_worker_task, pos, sources[pos], radii[pos], distance_dtype): k
                       for k, pos in enumerate(tasks)}
            for fut in as_completed(futures):
                chunk = fut.result()
                chunks[futures.pop(fut)] = chunk
                bar.update(len(chunk[0]))
        except BaseException:
            # Ctrl-C or a failed chunk: drop the queued work and do not wait for the running one.
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            _WORKER_BALLS = None
        pool.shutdown(wait=True)
    return _pack(chunks, n)


def default_workers() -> int:
    """Number of CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def truncated_distances(
    vertices: np.ndarray,
    faces: np.ndarray,
    sources: np.ndarray,
    radii: np.ndarray,
    method: str = "exact",
    *,
    progress: bool | None = None,
    workers: int | None = None,
    distance_dtype: type = np.float64,
) -> TruncatedBalls:
    """Distances from each source to every vertex within its radius.

    Parameters
    ----------
    vertices : (V, 3) float64 ndarray
    faces : (F, 3) int64 ndarray
    sources : (S,) int64 ndarray of vertex indices
    radii : (S,) float64 ndarray, truncation radius r of each source (units of ``vertices``)
    method : {"exact", "heat", "euclidean"}
    progress : bool or None
        Show a tqdm bar; None shows it for builds of at least 2,000 sources.
    workers : int or None
        Worker processes (forked, so the mesh is shared, not copied); None uses every core
        this process may use. The result does not depend on it, bit for bit.
    distance_dtype : numpy float dtype
        dtype of the stored distances (computed in float64 either way); float32 halves their
        memory for a float32 operator.

    Returns
    -------
    TruncatedBalls
        One CSR row per source.
    """
    if method not in _IMPLEMENTATIONS:
        raise ValueError(f"`geodesic` must be one of {BACKENDS}, got {method!r}")
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"`workers` must be >= 1 or None, got {workers}")
    labels = vertex_components(vertices.shape[0], faces)
    log.debug("truncated distances: %d sources, backend %s, %d workers", len(sources), method, workers)
    builder = _IMPLEMENTATIONS[method](vertices, faces, labels)
    sources, radii = np.asarray(sources, dtype=np.int64), np.asarray(radii, dtype=np.float64)
    return _all_balls(builder, sources, radii, workers, progress, np.dtype(distance_dtype).type)
