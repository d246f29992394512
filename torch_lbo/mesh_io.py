"""Loading meshes from files (OBJ, PLY, OFF, STL, GLB, ... through trimesh) into operator input.

Files carry more vertices than the surface has: an OBJ with texture coordinates or normals is
split at every seam (a textured cow with 2,930 real vertices loads as ~16,800), an STL is a soup
of independent triangles. :func:`load_mesh` glues coincident vertices back together, drops what
no face uses, and says what it changed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

__all__ = ["LoadedMesh", "load_mesh"]

log = logging.getLogger(__name__)


@dataclass
class LoadedMesh:
    """A mesh read by :func:`load_mesh`; unpacks as ``vertices, faces = load_mesh(path)``.

    Attributes
    ----------
    vertices : (V, 3) float64 tensor
    faces : (F, 3) int64 tensor
    source_index : (V,) int64 tensor
        For each vertex, the index of the first loaded vertex merged into it, in the order trimesh
        reads the file (the file's own order for PLY/OFF/STL/GLB; for OBJ, trimesh's order of the
        (position, texture, normal) combinations).
    vertex_map : (N,) int64 tensor
        For each loaded vertex, its index in ``vertices``, or -1 if it was dropped.
    report : dict
        Counts of what was changed: ``loaded_vertices``, ``loaded_faces``, ``merged_vertices``,
        ``unreferenced_vertices``, ``degenerate_faces``, ``duplicate_faces``.
    """

    vertices: torch.Tensor
    faces: torch.Tensor
    source_index: torch.Tensor
    vertex_map: torch.Tensor
    report: dict = field(default_factory=dict)

    def __iter__(self):
        return iter((self.vertices, self.faces))


def load_mesh(path: str | Path, *, merge_tolerance: float = 0.0) -> LoadedMesh:
    """Read a triangle mesh and make it a valid operator input.

    Parameters
    ----------
    path : str or Path
        Any format trimesh reads (OBJ, PLY, OFF, STL, GLB/GLTF, ...); scenes are concatenated.
    merge_tolerance : float
        Vertices closer than this (in each coordinate, after rounding to this grid) are merged;
        0 (default) merges exactly coincident positions, which is what seams and soups produce.

    Returns
    -------
    LoadedMesh

    Raises
    ------
    FileNotFoundError, ValueError
        Missing file, unreadable file, or a file without triangles.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"`path` {str(path)!r} is not a file")
    if not (merge_tolerance >= 0 and np.isfinite(merge_tolerance)):
        raise ValueError(f"`merge_tolerance` must be a finite number >= 0, got {merge_tolerance!r}")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds; the user needs the file and the cause
        raise ValueError(f"could not read a mesh from {str(path)!r}: {exc}") from exc
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if f.ndim != 2 or f.shape[0] == 0 or f.shape[1] != 3:
        raise ValueError(f"{str(path)!r} holds no triangles (got faces of shape {tuple(f.shape)})")
    n_loaded = len(v)

    key = v if merge_tolerance == 0 else np.round(v / merge_tolerance)
    _, first, group = np.unique(key, axis=0, return_index=True, return_inverse=True)
    group = group.reshape(-1)
    faces = group[f]
    degenerate = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    faces = faces[~degenerate]
    _, keep = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    n_duplicate = len(faces) - len(keep)
    faces = faces[np.sort(keep)]

    used = np.zeros(len(first), dtype=bool)
    used[faces.ravel()] = True
    new_index = np.full(len(first), -1, dtype=np.int64)
    new_index[used] = np.arange(int(used.sum()))
    faces = new_index[faces]
    # keep the file's order: merged vertex k sits where its first copy was
    order = np.argsort(first[used], kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    faces = rank[faces]
    source_index = first[used][order]
    vertex_map = np.full(n_loaded, -1, dtype=np.int64)
    alive = new_index[group] >= 0
    vertex_map[alive] = rank[new_index[group][alive]]

    report = {
        "loaded_vertices": n_loaded,
        "loaded_faces": len(f),
        "merged_vertices": int(n_loaded - len(first)),
        "unreferenced_vertices": int((~used).sum()),
        "degenerate_faces": int(degenerate.sum()),
        "duplicate_faces": int(n_duplicate),
    }
    changes = {k: val for k, val in report.items() if not k.startswith("loaded") and val}
    if changes:
        log.info("load_mesh(%s): %s", path.name, ", ".join(f"{k.replace('_', ' ')}: {val}" for k, val in changes.items()))
    return LoadedMesh(
        torch.from_numpy(np.ascontiguousarray(v[source_index])),
        torch.from_numpy(np.ascontiguousarray(faces)),
        torch.from_numpy(source_index),
        torch.from_numpy(vertex_map),
        report,
    )
