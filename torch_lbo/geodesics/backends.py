"""The geodesic backends: one class per way of computing truncated distances, in a registry.

A backend is a subclass of :class:`BallBackend` registered under its name with
:func:`register_backend`. It is built once per build from the mesh and answers, for a set of
sources and radii, the ball of each source: its vertices (any order) with their distances,
the source among them, nothing beyond the radius and nothing of another connected component.
:func:`torch_lbo.geodesics.truncated_distances` sorts, packs and parallelises; a backend only
computes. To add one: subclass, implement :meth:`BallBackend.ball` (or :meth:`BallBackend.balls`
for batched work, and :meth:`BallBackend.tasks` to choose how sources are grouped), decorate
with ``@register_backend("name")`` and import the module in ``geodesics/__init__.py``.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from ..mesh.geometry import unique_edges
from .balls import csr_gather, keep_sorted
from .colouring import colour_sources

__all__ = ["BACKENDS", "BallBackend", "EuclideanBalls", "ExactBalls", "HeatBalls", "register_backend"]

log = logging.getLogger(__name__)

#: name -> backend class, in the order they were registered
BACKENDS: dict[str, type[BallBackend]] = {}


def register_backend(name: str):
    """Class decorator: make a :class:`BallBackend` subclass available as ``geodesic=name``."""

    def decorate(cls: type[BallBackend]) -> type[BallBackend]:
        if name in BACKENDS:
            raise ValueError(f"a geodesic backend named {name!r} is already registered")
        cls.name = name
        BACKENDS[name] = cls
        return cls

    return decorate


class BallBackend:
    """Truncated balls of one mesh (the protocol every backend implements).

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    labels : (V,) int64, connected component of every vertex (edge connectivity)

    Attributes
    ----------
    name : str, the registry name (set by :func:`register_backend`)
    desc : str, the progress bar's label
    """

    name = ""
    desc = "geodesics"
    #: whether the backend's distances reproduce the paper's geodesics closely enough for the
    #: uncorrected eq. (14) to converge (docs/geodesics.md); eq. (14) warns otherwise
    converges_uncorrected = True
    #: whether the backend refuses edges shared by more than two faces (checked before the build)
    needs_manifold = False

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        self.vertices, self.faces, self.labels = vertices, faces, labels

    def tasks(self, sources: np.ndarray, radii: np.ndarray, workers: int) -> list[np.ndarray]:
        """How the sources are grouped into units of work (positions into ``sources``).

        Default: consecutive runs, many per worker so that every worker stays busy to the end,
        capped so that one task's balls stay small.
        """
        n = len(sources)
        size = max(16, min(1024, n // (workers * 16))) if workers > 1 else 256
        return [np.arange(a, min(a + size, n), dtype=np.int64) for a in range(0, n, size)]

    def balls(self, sources: np.ndarray, radii: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The (columns, distances) of each source's ball; default: :meth:`ball` per source."""
        return [self.ball(s, r) for s, r in zip(sources.tolist(), radii.tolist(), strict=True)]

    def ball(self, source: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(columns (k,) int64 sorted, distances (k,) float64) of one ball."""
        raise NotImplementedError(f"{type(self).__name__} implements neither `ball` nor `balls`")


def _max_edge(vertices: np.ndarray, faces: np.ndarray) -> float:
    e = unique_edges(faces)
    return float(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1).max())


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

        d = igl.exact_geodesic(
            pv,
            pf,
            np.array([source], dtype=np.int64),
            np.zeros(0, np.int64),
            targets.astype(np.int64),
            np.zeros(0, np.int64),
        )
        d = np.where((np.asarray(d) == 0) & (targets != source), np.inf, d)
    if d is None:  # pygeodesic prints its errors instead of raising them
        raise RuntimeError("pygeodesic failed on a geodesic patch")
    return np.asarray(d, dtype=np.float64)


@register_backend("exact")
class ExactBalls(BallBackend):
    """Exact polyhedral geodesics (Mitchell-Mount-Papadimitriou, Surazhsky et al. 2005).

    Through the `pygeodesic` wrapper of Kirsanov's C++ code, propagated only up to r_x on a local
    patch around each source. This is the backend that reproduces the paper's Table 1.
    """

    desc = "exact geodesics"
    #: MMP needs every edge shared by at most two faces
    needs_manifold = True

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        super().__init__(vertices, faces, labels)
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

    def ball(self, source: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        v, faces, s, r = self.vertices, self.faces, source, radius
        cand = np.asarray(self.tree.query_ball_point(v[s], r + self.margin), dtype=np.int64)
        cand = cand[self.labels[cand] == self.labels[s]]
        pf = np.unique(self.vf_face[csr_gather(self.vf_ptr, cand)])
        reach = np.linalg.norm(self.face_centre[pf] - v[s], axis=1) - self.face_radius[pf]
        pf = pf[reach <= r]
        pverts, pfaces = _relabel_patch(faces[pf])
        # Only vertices within Euclidean distance r can be within geodesic distance r.
        near = np.linalg.norm(v[pverts] - v[s], axis=1) <= r
        d = np.full(len(pverts), np.inf)
        d[near] = _exact_on_patch(v[pverts], pfaces, int(np.searchsorted(pverts, s)), np.flatnonzero(near))
        return keep_sorted(pverts, d, r, s)


# Heat-method balls are gathered among the vertices within this many r (plus an edge) in space:
# heat distances run a few percent short, never 20%.
_HEAT_REACH = 1.25


@register_backend("heat")
class HeatBalls(BallBackend):
    """The heat method (Crane et al. 2013) through potpourri3d, many sources per solve.

    Sources are coloured so that two of one colour are more than 2.5 r (plus two edges) apart:
    their balls are then disjoint and, within each ball, the multi-source distance is the
    distance to that ball's own source. One ``compute_distance_multisource`` per colour replaces
    one solve per source (one factorization for the whole build); each ball is shifted so that
    its source is at 0, as a single-source solve is. Its distances are a few percent too short
    near the source at every resolution, so the uncorrected eq. (14) built on them does not
    converge (docs/geodesics.md).
    """

    desc = "heat-method geodesics"
    converges_uncorrected = False

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        import potpourri3d as pp3d

        super().__init__(vertices, faces, labels)
        self.solver = pp3d.MeshHeatMethodDistanceSolver(vertices, faces)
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
        for s, r in zip(sources.tolist(), radii.tolist(), strict=True):
            cand = np.asarray(self.tree.query_ball_point(v[s], _HEAT_REACH * r + self.margin), dtype=np.int64)
            cand = cand[self.labels[cand] == self.labels[s]]
            out.append(keep_sorted(cand, d[cand] - d[s], r, s))
        return out


@register_backend("euclidean")
class EuclideanBalls(BallBackend):
    """Chord length ||p - x|| (the choice of Belkin et al. 2008), through the surface only.

    The candidates are the vertices within r in space (KD-tree), kept only when the surface
    connects them to the source inside that ball (a breadth-first search over the mesh's edges
    among the candidates): two sheets that pass within r of each other through the air (a thin
    plate, a folded sheet, fingers that nearly touch) are never coupled.
    """

    desc = "euclidean balls"
    converges_uncorrected = True

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> None:
        super().__init__(vertices, faces, labels)
        self.tree = cKDTree(vertices)
        n = vertices.shape[0]
        e = unique_edges(faces)
        both = np.concatenate([e, e[:, ::-1]])
        order = np.lexsort((both[:, 1], both[:, 0]))
        self.adj_ptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(both[:, 0], minlength=n), out=self.adj_ptr[1:])
        self.adj = both[order, 1]
        self._candidate = np.zeros(n, dtype=bool)  # scratch, reset after every ball
        self._reached = np.zeros(n, dtype=bool)

    def _through_surface(self, source: int, cand: np.ndarray) -> np.ndarray:
        """The candidates connected to the source by edges between candidates, sorted."""
        self._candidate[cand] = True
        self._reached[source] = True
        frontier, reached = np.array([source], dtype=np.int64), [np.array([source], dtype=np.int64)]
        while len(frontier):
            nb = self.adj[csr_gather(self.adj_ptr, frontier)]
            nb = np.unique(nb[self._candidate[nb] & ~self._reached[nb]])
            self._reached[nb] = True
            reached.append(nb)
            frontier = nb
        out = np.concatenate(reached)
        self._candidate[cand] = False
        self._reached[out] = False
        return np.sort(out)

    def ball(self, source: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        c = np.asarray(self.tree.query_ball_point(self.vertices[source], radius), dtype=np.int64)
        c = self._through_surface(source, c)
        d = np.linalg.norm(self.vertices[c] - self.vertices[source], axis=1)
        return keep_sorted(c, d, radius, source)
