"""Input validation at the door: every public entry point calls :func:`check_mesh`.

Each failure is a ``TypeError`` (wrong kind of object or dtype) or a ``ValueError`` (wrong shape
or value) whose message names the argument, echoes what was given and says how to fix it, in the
style of robust-laplacian ("`faces` should have shape (F,3), got (3,1024)").
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ..methods import user_stacklevel
from .geometry import edge_uses

__all__ = [
    "as_numpy",
    "as_path",
    "check_manifold_edges",
    "check_mesh",
    "check_orientation",
    "check_rows",
    "mesh_arrays",
    "non_manifold_edges",
]


def mesh_arrays(mesh_or_vertices: Any, faces: Any = None) -> tuple[Any, Any]:
    """``(vertices, faces)`` from a mesh object (a ``trimesh.Trimesh``, a :class:`~torch_lbo.LoadedMesh`,
    anything with ``.vertices`` and ``.faces``) when ``faces`` is None, else the two arguments as given.

    The arrays are returned as they are (not validated or converted): pass them on to :func:`check_mesh`.

    Raises
    ------
    TypeError
        ``faces`` is None and the first argument has no ``.vertices``/``.faces``.
    """
    if faces is not None:
        return mesh_or_vertices, faces
    if hasattr(mesh_or_vertices, "vertices") and hasattr(mesh_or_vertices, "faces"):
        return mesh_or_vertices.vertices, mesh_or_vertices.faces
    raise TypeError(
        f"got {type(mesh_or_vertices).__name__} and no faces: pass faces=... or a mesh with .vertices/.faces "
        "(e.g. a trimesh.Trimesh or the result of torch_lbo.load_mesh)"
    )


_HALF_WARNING = (
    "`vertices` are {dtype}: the operator is built in float64, but the coordinates were already rounded to "
    "half precision (2-3 significant digits), which costs accuracy; pass float32/float64 vertices"
)


def as_numpy(x: Any, name: str) -> np.ndarray:
    """Convert a tensor or array-like to a NumPy array without copying when possible."""
    try:
        import torch

        if isinstance(x, torch.Tensor):
            return x.detach().cpu().numpy()
    except ImportError:  # pragma: no cover - torch is a hard dependency
        pass
    try:
        return np.asarray(x)
    except Exception as exc:  # ragged lists and the like
        raise TypeError(f"`{name}` must be a tensor or array of numbers, got {type(x).__name__} ({exc})") from exc


def as_path(path: Any, name: str = "path") -> Path:
    """A path argument as a ``Path``, with ``~`` and environment variables (``$HOME``,
    ``${SCRATCH}``, ``%USERPROFILE%``) expanded.

    Raises
    ------
    TypeError
        ``path`` is not a ``str`` or ``os.PathLike`` (the message names ``name``).
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"`{name}` must be a str or a path, got {type(path).__name__} ({path!r})")
    return Path(os.path.expanduser(os.path.expandvars(os.fspath(path))))


def _check_vertices(vertices: Any) -> np.ndarray:
    try:
        import torch

        if isinstance(vertices, torch.Tensor) and vertices.dtype in (torch.float16, torch.bfloat16):
            warnings.warn(
                _HALF_WARNING.format(dtype=str(vertices.dtype).replace("torch.", "")),
                UserWarning,
                stacklevel=user_stacklevel(),
            )
            vertices = vertices.detach().to(torch.float64)
    except ImportError:  # pragma: no cover - torch is a hard dependency
        pass
    v = as_numpy(vertices, "vertices")
    if v.dtype == np.float16:
        warnings.warn(_HALF_WARNING.format(dtype="float16"), UserWarning, stacklevel=user_stacklevel())
        v = v.astype(np.float64)
    if v.dtype == bool or not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)):
        raise TypeError(f"`vertices` must hold real numbers (float32/float64), got dtype {v.dtype}")
    if v.ndim != 2 or v.shape[1] != 3:
        hint = ""
        if v.ndim == 2 and v.shape[0] == 3:
            hint = "; it looks transposed: pass `vertices.T`"
        elif v.ndim == 3:
            hint = "; batches of meshes are built one mesh at a time"
        raise ValueError(f"`vertices` should have shape (V,3), got {tuple(v.shape)}{hint}")
    if v.shape[0] < 3:
        raise ValueError(f"`vertices` should hold at least 3 vertices, got {v.shape[0]}")
    v = v.astype(np.float64, copy=False)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        idx = np.flatnonzero(bad)
        raise ValueError(
            f"`vertices` contains NaN or inf in {idx.size} row(s), first at index "
            f"{idx[:5].tolist()}: clean or drop those vertices before building the operator"
        )
    return np.ascontiguousarray(v)


def _check_faces(faces: Any, n_vertices: int) -> np.ndarray:
    f = as_numpy(faces, "faces")
    if f.dtype == bool or not np.issubdtype(f.dtype, np.integer):
        if np.issubdtype(f.dtype, np.floating) and f.size and np.all(np.isfinite(f)) and np.all(f == np.round(f)):
            hint = ": they look like whole numbers, convert with `faces.long()` / `faces.astype(np.int64)`"
        else:
            hint = ""
        raise TypeError(f"`faces` must be an integer array of vertex indices, got dtype {f.dtype}{hint}")
    if f.ndim != 2 or f.shape[1] != 3:
        hint = ""
        if f.ndim == 2 and f.shape[0] == 3:
            hint = "; it looks transposed: pass `faces.T`"
        elif f.ndim == 2 and f.shape[1] == 4:
            hint = "; quads are not supported: split each quad into two triangles"
        raise ValueError(f"`faces` should have shape (F,3), got {tuple(f.shape)}{hint}")
    if f.shape[0] == 0:
        raise ValueError("`faces` is empty: the operator needs at least one triangle")
    f = f.astype(np.int64, copy=False)
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= n_vertices:
        raise ValueError(
            f"`faces` indices must lie in [0, {n_vertices - 1}] for {n_vertices} vertices, "
            f"got range [{lo}, {hi}]" + ("; 1-based indices? subtract 1" if lo >= 1 and hi == n_vertices else "")
        )
    return np.ascontiguousarray(f)


def check_mesh(vertices: Any, faces: Any, *, allow_flat: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh and return it as contiguous float64 / int64 NumPy arrays.

    Parameters
    ----------
    vertices : (V, 3) float tensor or array; float16/bfloat16 are converted to float64 with a
        ``UserWarning`` (they were rounded to half precision before the operator sees them)
    faces : (F, 3) integer tensor or array, indices into ``vertices``
    allow_flat : let zero-area (collinear) triangles through, for the builders that handle them
        (``method="intrinsic-delaunay"``: robust-laplacian mollifies their edge lengths)

    Returns
    -------
    vertices : (V, 3) float64 ndarray
    faces : (F, 3) int64 ndarray

    Raises
    ------
    TypeError
        Wrong dtype (complex or boolean vertices, non-integer faces).
    ValueError
        Wrong shape, NaN/inf coordinates, out-of-range indices, repeated indices in a face,
        zero-area faces, or vertices that no face references.
    """
    v = _check_vertices(vertices)
    f = _check_faces(faces, v.shape[0])

    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    if repeated.any():
        idx = np.flatnonzero(repeated)
        raise ValueError(
            f"`faces` has {idx.size} triangle(s) that repeat a vertex index (first: face "
            f"{idx[0]} = {f[idx[0]].tolist()}): remove degenerate faces first "
            "(e.g. trimesh's `mesh.update_faces(mesh.nondegenerate_faces())`)"
        )

    e1 = v[f[:, 1]] - v[f[:, 0]]
    e2 = v[f[:, 2]] - v[f[:, 0]]
    double_area = np.linalg.norm(np.cross(e1, e2), axis=1)
    # Relative test: an area tiny compared with the squared edge lengths of its own triangle is
    # a needle/cap that makes A(p) and the geodesics meaningless at that face.
    scale = np.maximum((e1 * e1).sum(1), (e2 * e2).sum(1))
    flat = double_area <= 1e-12 * scale
    if flat.any() and not allow_flat:
        idx = np.flatnonzero(flat)
        raise ValueError(
            f"`faces` has {idx.size} zero-area (collinear) triangle(s), first: face {idx[0]} = "
            f"{f[idx[0]].tolist()}: remove them before building the operator "
            "(e.g. trimesh's `mesh.update_faces(mesh.nondegenerate_faces())`)"
        )

    key = np.sort(f, axis=1)
    if v.shape[0] < 2**21:  # one int64 per triangle: a 1-D sort, an order of magnitude faster
        n = np.int64(v.shape[0])
        key = (key[:, 0] * n + key[:, 1]) * n + key[:, 2]
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = first[counts > 1]
        raise ValueError(
            f"`faces` has {int((counts - 1).sum())} duplicate triangle(s) (first: face {dup.min()} = "
            f"{f[dup.min()].tolist()}): they count the same area twice; drop them first "
            "(e.g. `np.unique(np.sort(faces, 1), axis=0)` or trimesh's `mesh.update_faces(mesh.unique_faces())`)"
        )

    used = np.zeros(v.shape[0], dtype=bool)
    used[f.ravel()] = True
    if not used.all():
        idx = np.flatnonzero(~used)
        raise ValueError(
            f"`vertices` has {idx.size} vertex/vertices that no face references (first: "
            f"{idx[:5].tolist()}): they have no area and no neighbours; drop them first "
            "(e.g. trimesh's `mesh.remove_unreferenced_vertices()`)"
        )
    return v, f


def check_arrays(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    """The cheap part of :func:`check_mesh`: shapes, dtypes, finite coordinates, indices in range.

    O(V + F) and no sort, for stages that are handed arrays in pieces (the local fit's chunks);
    returns contiguous float64 / int64 arrays.
    """
    v = _check_vertices(vertices)
    return v, _check_faces(faces, v.shape[0])


def check_rows(rows: Any, n_vertices: int) -> np.ndarray | None:
    """Validate the optional ``rows=`` argument: 1-D integer vertex indices in range."""
    if rows is None:
        return None
    r = as_numpy(rows, "rows")
    if r.ndim == 0:
        r = r.reshape(1)
    if r.size == 0:
        raise ValueError("`rows` is empty: pass None for all rows or at least one vertex index")
    if r.dtype == bool or not np.issubdtype(r.dtype, np.integer):
        raise TypeError(f"`rows` must be integer vertex indices, got dtype {r.dtype}")
    if r.ndim != 1:
        raise ValueError(f"`rows` should have shape (R,), got {tuple(r.shape)}")
    r = r.astype(np.int64, copy=False)
    lo, hi = int(r.min()), int(r.max())
    if lo < 0 or hi >= n_vertices:
        raise ValueError(
            f"`rows` indices must lie in [0, {n_vertices - 1}] for {n_vertices} vertices, got range [{lo}, {hi}]"
        )
    return np.ascontiguousarray(r)


def _directed_edges(faces: np.ndarray) -> np.ndarray:
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def non_manifold_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges shared by 3 or more triangles (sorted pairs, shape (N, 2), ascending) and how many
    triangles share each, shape (N,)."""
    edges, counts = edge_uses(faces)
    bad = counts > 2
    return edges[bad], counts[bad]


def _non_manifold_text(edges: np.ndarray, counts: np.ndarray) -> str:
    return (
        f"`faces` has {len(edges)} non-manifold edge(s) shared by 3 or more triangles (first: edge "
        f"{edges[0].tolist()}, {int(counts[0])} triangles)"
    )


def check_manifold_edges(
    faces: np.ndarray,
    why: str = "exact geodesics (geodesic='exact') need a manifold mesh",
    fix: str = "use another geodesic backend: geodesic='windows', 'dgpc', 'heat' or 'euclidean'",
) -> None:
    """Refuse edges shared by more than two triangles (fins, T-junction sheets).

    The exact geodesic code (MMP) assumes every edge has at most two faces and crashes the
    process on such meshes, so eq. (14) calls this for ``geodesic="exact"``.

    Parameters
    ----------
    faces : (F, 3) int64, checked
    why : why a manifold mesh is needed, for the message
    fix : what to do instead, for the message (after "Repair it (...), or")
    """
    edges, counts = non_manifold_edges(faces)
    if len(edges):
        raise ValueError(
            f"{_non_manifold_text(edges, counts)}: {why}. Repair it (split or remove the extra sheets), or {fix}"
        )


def check_orientation(faces: np.ndarray) -> None:
    """Refuse inconsistently oriented faces, where a signed curvature would flip sign.

    Two triangles that share an edge must traverse it in opposite directions; no orientation is
    consistent across an edge of 3 or more triangles, so a non-manifold edge is refused first,
    named as such. The operator itself does not depend on orientation; only
    :func:`torch_lbo.mean_curvature` calls this.
    """
    check_manifold_edges(
        faces,
        why="no orientation is consistent across such an edge, so the sign of H is undefined there",
        fix="use mean_curvature_normal, which needs no orientation",
    )
    d = _directed_edges(faces).astype(np.int64)
    n = np.int64(d.max()) + 1
    uniq, counts = np.unique(d[:, 0] * n + d[:, 1], return_counts=True)  # one int64 key per directed edge
    bad = counts > 1
    if bad.any():
        first = uniq[np.argmax(bad)]
        raise ValueError(
            f"`faces` are not consistently oriented ({int(bad.sum())} edge(s) traversed twice in the same "
            f"direction, first: {[int(first // n), int(first % n)]}): the sign of H would be arbitrary. Fix the "
            "winding (e.g. trimesh's `trimesh.repair.fix_winding(mesh)`), or use mean_curvature_normal, "
            "which needs no orientation"
        )
