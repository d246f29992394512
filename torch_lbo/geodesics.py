"""Truncated distances d(p, x) <= r_x from a set of source vertices, for three backends.

``"exact"``
    Exact polyhedral geodesics (Mitchell-Mount-Papadimitriou, Surazhsky et al. 2005, through
    the `pygeodesic` wrapper of Kirsanov's C++ code), propagated only up to r_x on a local patch
    around each source. This is the backend that reproduces the paper's Table 1 and the default.
``"heat"``
    The heat method (Crane et al. 2013) through potpourri3d. Its distances are a few percent too
    short near the source at every resolution, so the operator built on them does not converge
    (see docs/geodesics.md); kept for comparison.
``"euclidean"``
    Chord length ||p - x|| (the choice of Belkin et al. 2008), by KD-tree.

Every backend returns the ball of each source as one CSR row (source included, at distance 0),
and never crosses between connected components, even when they touch in space.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from .geometry import unique_edges, vertex_components

__all__ = ["BACKENDS", "TruncatedBalls", "truncated_distances"]

log = logging.getLogger(__name__)

BACKENDS = ("exact", "heat", "euclidean")

# Builds with fewer sources finish in well under a couple of seconds: no progress bar for them.
_PROGRESS_MIN_SOURCES = 2000


@dataclass
class TruncatedBalls:
    """The balls V_r(x) of a set of sources, in CSR layout.

    Attributes
    ----------
    indptr : (S+1,) int64
        Row ``i`` (source ``sources[i]``) owns ``indices[indptr[i]:indptr[i+1]]``.
    indices : (nnz,) int64
        Vertex indices p of the ball, sorted within each row; the source itself is included.
    distances : (nnz,) float64
        d(p, x), in the units of the vertices.
    """

    indptr: np.ndarray
    indices: np.ndarray
    distances: np.ndarray

    @property
    def sizes(self) -> np.ndarray:
        """Number of vertices in each ball, shape (S,)."""
        return np.diff(self.indptr)


def _pack(cols: list[np.ndarray], dists: list[np.ndarray]) -> TruncatedBalls:
    sizes = np.array([len(c) for c in cols], dtype=np.int64)
    indptr = np.zeros(len(cols) + 1, dtype=np.int64)
    np.cumsum(sizes, out=indptr[1:])
    if cols:
        indices = np.concatenate(cols).astype(np.int64, copy=False)
        distances = np.concatenate(dists).astype(np.float64, copy=False)
    else:
        indices = np.zeros(0, np.int64)
        distances = np.zeros(0, np.float64)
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


def _connected_patch(patch_faces: np.ndarray, source: int) -> tuple[np.ndarray, np.ndarray]:
    """The faces of the patch edge-connected to ``source``, relabelled 0..P-1.

    Returns the patch's global vertex indices (sorted) and its relabelled faces.
    """
    pverts, local = np.unique(patch_faces, return_inverse=True)
    local = local.reshape(-1, 3)
    e = np.concatenate([local[:, [0, 1]], local[:, [1, 2]]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(pverts),) * 2)
    _, lab = connected_components(adj, directed=False)
    keep_lab = lab[np.searchsorted(pverts, source)]
    if (lab != keep_lab).any():
        keep = lab[local[:, 0]] == keep_lab
        return _connected_patch(patch_faces[keep], source)
    return pverts, local


def _exact_on_patch(pv: np.ndarray, pf: np.ndarray, source: int, targets: np.ndarray) -> np.ndarray:
    """Exact distances from ``source`` to ``targets`` on one patch; inf where not reached."""
    import pygeodesic.geodesic as pg

    alg = pg.PyGeodesicAlgorithmExact(pv, pf)
    try:
        d, _ = alg.geodesicDistances(np.array([source], dtype=np.int32), targets.astype(np.int32))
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


def _exact(vertices, faces, sources, radii, labels, progress) -> TruncatedBalls:
    tree = cKDTree(vertices)
    e = unique_edges(faces)
    # A shortest path of length <= r stays inside the Euclidean ball of radius r around the
    # source, so every face it crosses has a vertex within r + (longest edge): that patch gives
    # the same distances as the whole mesh for every vertex of the ball.
    margin = float(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1).max())
    n = vertices.shape[0]
    in_patch = np.zeros(n, dtype=bool)
    # vertex -> incident faces, as CSR, to collect a patch's faces without scanning all faces
    order = np.argsort(faces.ravel(), kind="stable")
    vf_face = order // 3
    vf_ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(faces.ravel(), minlength=n), out=vf_ptr[1:])

    cols_out, dist_out = [], []
    with _progress(len(sources), "exact geodesics", progress) as bar:
        for s, r in zip(sources.tolist(), radii.tolist()):
            cand = np.asarray(tree.query_ball_point(vertices[s], r + margin), dtype=np.int64)
            cand = cand[labels[cand] == labels[s]]
            in_patch[cand] = True
            pf = np.unique(vf_face[_csr_gather(vf_ptr, cand)])
            pf = pf[in_patch[faces[pf]].all(axis=1)]
            in_patch[cand] = False
            pverts, pfaces = _connected_patch(faces[pf], s)
            # Only vertices within Euclidean distance r can be within geodesic distance r.
            near = np.linalg.norm(vertices[pverts] - vertices[s], axis=1) <= r
            d = np.full(len(pverts), np.inf)
            d[near] = _exact_on_patch(vertices[pverts], pfaces, int(np.searchsorted(pverts, s)), np.flatnonzero(near))
            c, dd = _keep_sorted(pverts, np.asarray(d), r, s)
            cols_out.append(c)
            dist_out.append(dd)
            bar.update(1)
    return _pack(cols_out, dist_out)


def _heat(vertices, faces, sources, radii, labels, progress) -> TruncatedBalls:
    import potpourri3d as pp3d

    solver = pp3d.MeshHeatMethodDistanceSolver(vertices, faces)
    cols_out, dist_out = [], []
    all_idx = np.arange(vertices.shape[0])
    with _progress(len(sources), "heat-method geodesics", progress) as bar:
        for s, r in zip(sources.tolist(), radii.tolist()):
            d = np.asarray(solver.compute_distance(int(s)), dtype=np.float64)
            same = labels == labels[s]
            c, dd = _keep_sorted(all_idx[same], d[same], r, s)
            cols_out.append(c)
            dist_out.append(dd)
            bar.update(1)
    return _pack(cols_out, dist_out)


def _euclidean(vertices, faces, sources, radii, labels, progress) -> TruncatedBalls:
    tree = cKDTree(vertices)
    cols_out, dist_out = [], []
    with _progress(len(sources), "euclidean balls", progress) as bar:
        for s, r in zip(sources.tolist(), radii.tolist()):
            c = np.asarray(tree.query_ball_point(vertices[s], r), dtype=np.int64)
            c = c[labels[c] == labels[s]]
            d = np.linalg.norm(vertices[c] - vertices[s], axis=1)
            c, d = _keep_sorted(c, d, r, s)
            cols_out.append(c)
            dist_out.append(d)
            bar.update(1)
    return _pack(cols_out, dist_out)


_IMPLEMENTATIONS = {"exact": _exact, "heat": _heat, "euclidean": _euclidean}


def truncated_distances(
    vertices: np.ndarray,
    faces: np.ndarray,
    sources: np.ndarray,
    radii: np.ndarray,
    method: str = "exact",
    *,
    progress: bool | None = None,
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

    Returns
    -------
    TruncatedBalls
        One CSR row per source.
    """
    if method not in _IMPLEMENTATIONS:
        raise ValueError(f"`geodesic` must be one of {BACKENDS}, got {method!r}")
    labels = vertex_components(vertices.shape[0], faces)
    log.debug("truncated distances: %d sources, backend %s", len(sources), method)
    return _IMPLEMENTATIONS[method](vertices, faces, np.asarray(sources), np.asarray(radii), labels, progress)
