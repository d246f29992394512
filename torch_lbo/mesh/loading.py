"""Loading meshes from files (OBJ, PLY, OFF, STL, GLB, ... ) into operator input.

Files carry more vertices than the surface has: an OBJ with texture coordinates or normals is
split at every seam (a textured cow with 2,930 real vertices loads as ~16,800), an STL is a soup
of independent triangles. :func:`load_mesh` glues coincident vertices back together, drops what
no face uses and the faces the operator cannot use, and says what it changed. Its output passes
:func:`torch_lbo.mesh.checks.check_mesh` and :func:`~torch_lbo.mesh.checks.check_manifold_edges`.

OBJ files are read by a geometry-only parser here (materials, textures and the imaging packages
they need are never touched) and triangle strips in PLY files are decoded here; everything else
goes through trimesh with ``process=False``. Vertex indices in the result always refer to the
file's own vertex list (``v`` lines of an OBJ, the vertex element of a PLY/OFF).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .checks import as_path
from .readers import read_geometry
from .report import bad_edges as _bad_edges
from .report import face_defects as _clean
from .report import vertex_fans as _fans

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
        For each vertex, the index in the file's vertex list of the first file vertex merged into
        it (OBJ: the order of the ``v`` lines; PLY/OFF: the vertex element; STL/GLB: trimesh's
        order of the loaded vertices).
    vertex_map : (N,) int64 tensor
        For each vertex of the file's vertex list, its index in ``vertices``, or -1 if it was
        dropped.
    report : dict
        Counts of what was changed: ``loaded_vertices`` (the file's vertex list), ``loaded_faces``,
        ``merged_vertices`` (for an OBJ including the seam copies, the position/texture/normal
        combinations that a seam-splitting loader would make separate vertices of),
        ``unreferenced_vertices``, ``degenerate_faces`` (repeated-vertex or zero-area triangles),
        ``duplicate_faces``; and, only where nonzero, ``unmerged_vertices`` (coincident vertices
        left apart because gluing them would have made an edge non-manifold, a vertex a bowtie,
        or two faces' windings disagree), ``nonfinite_faces`` (triangles on NaN/inf vertices),
        ``triangulated_polygons`` (OBJ/PLY polygons split into fans) and ``strip_triangles``
        (triangles decoded from PLY triangle strips).
    """

    vertices: torch.Tensor
    faces: torch.Tensor
    source_index: torch.Tensor
    vertex_map: torch.Tensor
    report: dict = field(default_factory=dict)

    def __iter__(self):
        return iter((self.vertices, self.faces))

    def __repr__(self) -> str:
        changes = {k: v for k, v in self.report.items() if not k.startswith("loaded") and v}
        return (
            f"LoadedMesh({len(self.vertices)} vertices, {len(self.faces)} faces, "
            f"from {len(self.vertex_map)} file vertices; changes: {changes or 'none'})"
        )


# --------------------------------------------------------------------------------------- readers


def _safe_labels(f_file: np.ndarray, pos: np.ndarray, group: np.ndarray) -> tuple[np.ndarray, int]:
    """Merge labels (file vertex -> label) with the merges that would break the topology undone.

    A merge is undone where the glued mesh has an edge with 3+ faces, an edge traversed twice in the
    same direction, or a vertex with several fans of faces (a bowtie) that the file itself did not
    have. Returns the labels and how many file vertices were left unmerged.
    """
    n_file = len(pos)
    rep, flat, dup = _clean(f_file, pos)
    base = f_file[~(rep | flat | dup)]
    nm0, or0 = _bad_edges(base)
    fans0 = _fans(base, n_file)[0] if len(base) else np.zeros(n_file, dtype=np.int64)
    labels = group.copy()
    pinned = np.zeros(n_file, dtype=bool)
    for _ in range(20):
        n_lab = int(labels.max()) + 1
        fl = labels[f_file]
        rep, flat, dup = _clean(fl, pos[_first_of(labels, n_lab)])
        keep = ~(rep | flat | dup)
        fl = fl[keep]
        nm, orient = _bad_edges(fl)
        inherited = {tuple(e) for e in np.sort(labels[nm0], axis=1)} | {tuple(e) for e in labels[or0]}
        new_nm = [e for e in map(tuple, nm) if e not in inherited]
        new_or = [e for e in map(tuple, orient) if e not in inherited]
        undo = np.zeros(n_lab, dtype=bool)
        if new_nm or new_or:
            undo[np.asarray(new_nm + new_or, dtype=np.int64).ravel()] = True
        else:
            fans, comp = _fans(fl, n_lab)
            max0 = np.zeros(n_lab, dtype=np.int64)
            np.maximum.at(max0, labels, fans0)
            bowtie = (fans > 1) & (fans > max0)
            if not bowtie.any():
                return labels, int(pinned.sum())
            # split each bowtie vertex into one vertex per fan: a file vertex joins its corners' fan
            corner_file = f_file[keep].ravel()
            fan_of = np.full(n_file, -1, dtype=np.int64)
            hit = bowtie[labels[corner_file]]
            np.maximum.at(fan_of, corner_file[hit], comp[hit])
            move = (fan_of >= 0) & bowtie[labels]
            _, new = np.unique(np.stack([labels[move], fan_of[move]], 1), axis=0, return_inverse=True)
            labels[move] = n_lab + new.reshape(-1)
            pinned[move] = True
            continue
        sizes = np.bincount(labels, minlength=n_lab)
        undo &= sizes > 1
        if not undo.any():
            return labels, int(pinned.sum())
        move = undo[labels]
        labels[move] = n_lab + np.arange(int(move.sum()))
        pinned[move] = True
    return labels, int(pinned.sum())


def _first_of(labels: np.ndarray, n_lab: int) -> np.ndarray:
    """For each label, the first file vertex carrying it (n_lab entries; -1-free for used labels)."""
    first = np.full(n_lab, len(labels), dtype=np.int64)
    np.minimum.at(first, labels, np.arange(len(labels)))
    return np.minimum(first, len(labels) - 1)


# ---------------------------------------------------------------------------------------- public


def load_mesh(path: str | Path, *, merge_tolerance: float = 0.0, allow_nonmanifold: bool = False) -> LoadedMesh:
    """Read a triangle mesh and make it a valid operator input.

    Parameters
    ----------
    path : str or Path (``~`` and environment variables are expanded)
        OBJ and PLY (with faces or triangle strips) are read here; any other format trimesh reads
        (OFF, STL, GLB/GLTF, ...) through trimesh, scenes concatenated. Materials and textures are
        never loaded, so no imaging package is needed.
    merge_tolerance : float
        Vertices closer than this (in each coordinate, after rounding to this grid) are merged;
        0 (default) merges exactly coincident positions, which is what seams and soups produce.
        A merge that would make an edge non-manifold, a vertex a bowtie or two windings disagree
        (sheets that only touch) is undone and counted as ``unmerged_vertices``.
    allow_nonmanifold : bool
        Edges with 3 or more triangles that the file itself has are refused by default (eq. (14)'s
        exact geodesics and a signed :func:`torch_lbo.mean_curvature` need a manifold mesh); True
        keeps them, for the operators that accept them (``method="fit"``, ``diffusion_operator``,
        eq. (14) with ``geodesic`` other than ``"exact"``).

    Returns
    -------
    LoadedMesh
        Passes :func:`~torch_lbo.mesh.checks.check_mesh` and (unless ``allow_nonmanifold``)
        :func:`~torch_lbo.mesh.checks.check_manifold_edges`; consistently wound where the file was.

    Raises
    ------
    FileNotFoundError, ValueError
        Missing file, unreadable file, a file without usable triangles, or non-manifold edges.
    """
    path = as_path(path)
    if not path.is_file():
        raise FileNotFoundError(f"`path` {str(path)!r} is not a file")
    if not (merge_tolerance >= 0 and np.isfinite(merge_tolerance)):
        raise ValueError(f"`merge_tolerance` must be a finite number >= 0, got {merge_tolerance!r}")
    try:
        v, f, extra = read_geometry(path)
    except Exception as exc:  # parsers raise many kinds; the user needs the file and the cause
        raise ValueError(f"could not read a mesh from {str(path)!r}: {exc}") from exc
    if f.ndim != 2 or f.shape[0] == 0 or f.shape[1] != 3:
        raise ValueError(f"{str(path)!r} holds no triangles (got faces of shape {tuple(f.shape)})")
    n_loaded, n_faces = len(v), len(f)
    if f.min() < 0 or f.max() >= n_loaded:
        raise ValueError(
            f"{str(path)!r}: face indices range over [{f.min()}, {f.max()}] but the file has {n_loaded} vertices"
        )

    finite = np.isfinite(v).all(axis=1)
    nonfinite = ~finite[f].all(axis=1)
    f = f[~nonfinite]
    if len(f) == 0:
        raise ValueError(f"{str(path)!r}: every triangle uses a NaN/inf vertex coordinate")
    key = np.where(finite[:, None], v, 0.0) if merge_tolerance == 0 else np.round(np.nan_to_num(v) / merge_tolerance)
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    group[~finite] = group.max() + 1 + np.arange(int((~finite).sum()))  # never merge NaN rows
    labels, n_unmerged = _safe_labels(f, v, group)

    n_lab = int(labels.max()) + 1
    first = _first_of(labels, n_lab)
    faces = labels[f]
    rep, flat, dup = _clean(faces, v[first])
    faces = faces[~(rep | flat | dup)]
    if len(faces) == 0:
        raise ValueError(f"{str(path)!r}: all {n_faces} triangles are degenerate (zero area or a repeated vertex)")
    nm, _ = _bad_edges(faces)
    if len(nm) and not allow_nonmanifold:
        a, b = first[nm[0]]
        raise ValueError(
            f"{str(path)!r} has {len(nm)} non-manifold edge(s) shared by 3 or more triangles in the file itself "
            f"(first: between vertices {a} and {b} of the file): eq. (14)'s exact geodesics and a signed "
            "mean_curvature need a manifold mesh. Split or remove the extra sheets, or load with "
            "allow_nonmanifold=True: the default operator (method='fit') and diffusion_operator accept it "
            "(their docstrings say what they do at such edges)"
        )

    present = np.zeros(n_lab, dtype=bool)
    present[labels] = True
    used = np.zeros(n_lab, dtype=bool)
    used[faces.ravel()] = True
    # keep the file's order: merged vertex k sits where its first copy was
    kept = np.flatnonzero(used)
    order = np.argsort(first[kept], kind="stable")
    new_index = np.full(n_lab, -1, dtype=np.int64)
    new_index[kept[order]] = np.arange(len(kept))
    faces = new_index[faces]
    source_index = first[kept[order]]
    vertex_map = new_index[labels]

    report = {
        "loaded_vertices": n_loaded,
        "loaded_faces": n_faces,
        "merged_vertices": int(n_loaded - present.sum()) + int(extra.pop("_seam_copies", 0)),
        "unreferenced_vertices": int((present & ~used).sum()),
        "degenerate_faces": int(rep.sum() + flat.sum()),
        "duplicate_faces": int(dup.sum()),
    }
    for k, val in (("unmerged_vertices", n_unmerged), ("nonfinite_faces", int(nonfinite.sum())), *extra.items()):
        if val:
            report[k] = int(val)
    changes = {k: val for k, val in report.items() if not k.startswith("loaded") and val}
    if changes:
        text = ", ".join(f"{k.replace('_', ' ')}: {val}" for k, val in changes.items())
        log.info("load_mesh(%s): %s", path.name, text)
    return LoadedMesh(
        torch.from_numpy(np.ascontiguousarray(v[source_index])),
        torch.from_numpy(np.ascontiguousarray(faces)),
        torch.from_numpy(source_index),
        torch.from_numpy(vertex_map),
        report,
    )
