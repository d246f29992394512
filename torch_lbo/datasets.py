"""Precompute operators and eigenbases for a dataset of meshes, on any ``concurrent.futures.Executor``.

Every mesh goes through :func:`torch_lbo.cache.cached_operator` (or
:func:`torch_lbo.cache.cached_eigenbasis`), so the work is resumable
(an interrupted run keeps every file it finished; a rerun only builds what is missing) and a
finished dataset costs one hash and one load per mesh. The default executor is a process pool;
a Dask ``distributed.Client.get_executor()`` or Ray's ``ray.util.ActorPool``-backed executors
plug in the same way (see docs/learning.md).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from .cache import cache_path, cached_eigenbasis, cached_operator, eigenbasis_path
from .mesh.checks import as_path
from .mesh.loading import load_mesh
from .progress import progress_bar

__all__ = ["mesh_files", "precompute_eigenbases", "precompute_operators"]

log = logging.getLogger(__name__)

_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")


def mesh_files(directory: str | Path) -> list[Path]:
    """Mesh files (by suffix) in a directory, recursively, sorted (``~`` and variables expanded).

    Raises
    ------
    NotADirectoryError
        ``directory`` is not a folder (a plain ``rglob`` would silently find nothing).
    """
    folder = as_path(directory, "directory")
    if not folder.is_dir():
        raise NotADirectoryError(f"`directory` {str(directory)!r} is not a folder (expanded: {str(folder)!r})")
    return sorted(p for p in folder.rglob("*") if p.suffix.lower() in _SUFFIXES)


def _mesh(item: Any):
    return load_mesh(item) if isinstance(item, (str, Path)) else item


def _one(item: Any, cache_dir: str, options: dict[str, Any]) -> str:
    v, f = _mesh(item)
    cached_operator(v, f, cache_dir=cache_dir, **options)
    return str(cache_path(v, f, cache_dir, **options))


def _one_basis(item: Any, cache_dir: str, k: int, element: str) -> str:
    v, f = _mesh(item)
    cached_eigenbasis(v, f, k, cache_dir=cache_dir, element=element)
    return str(eigenbasis_path(v, f, k, cache_dir, element))


def _run(items: list, task, args: tuple, executor: Executor | None, progress: bool | None, what: str) -> list[Path]:
    """``task(item, *args)`` for every item on the executor (a process pool when None), in order."""
    own = executor is None
    pool = ProcessPoolExecutor() if own else executor
    out: list[Path | None] = [None] * len(items)
    try:
        futures = {pool.submit(task, item, *args): k for k, item in enumerate(items)}
        with progress_bar(len(items), what, progress, unit="mesh", auto_min=1) as bar:
            for fut in as_completed(futures):
                out[futures[fut]] = Path(fut.result())
                bar.update(1)
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)
    log.info("precompute %s: %d meshes", what, len(items))
    return out  # type: ignore[return-value]


def precompute_operators(
    meshes: str | Path | Sequence[Any] | Iterable[Any],
    cache_dir: str | Path,
    *,
    executor: Executor | None = None,
    progress: bool | None = None,
    **options: Any,
) -> list[Path]:
    """Build (or find in the cache) the operator of every mesh.

    Parameters
    ----------
    meshes : a directory, or a list of file paths and/or (vertices, faces) pairs
    cache_dir : where the operator files go (one per mesh and option set)
    executor : any ``concurrent.futures.Executor``; default a process pool over all cores
        (each build then runs with ``workers=1``, the parallelism being across meshes)
    progress : tqdm bar over meshes (True, False, or None: shown for one mesh or more)
    **options : options of :class:`torch_lbo.LocalizedLBO` (``method="intrinsic-delaunay"`` for
        the operator of the explicit diffusions and energies)

    Returns
    -------
    list of Path, the operator file of each mesh, in input order; load one with
    ``LocalizedLBO.load(path)``.
    """
    items = mesh_files(meshes) if isinstance(meshes, (str, Path)) else list(meshes)
    options = {"workers": 1, "progress": False, **options}
    return _run(items, _one, (str(as_path(cache_dir, "cache_dir")), options), executor, progress, "operators")


def precompute_eigenbases(
    meshes: str | Path | Sequence[Any] | Iterable[Any],
    cache_dir: str | Path,
    k: int,
    *,
    element: str = "p2",
    executor: Executor | None = None,
    progress: bool | None = None,
) -> list[Path]:
    """Solve (or find in the cache) the eigenbasis of every mesh: :func:`torch_lbo.spectral.eigs`
    ``(V, F, k=k, element=element)``, the high-order basis by default, for the spectral layers and
    descriptors. Arguments as :func:`precompute_operators`; load a file with
    :func:`torch_lbo.cache.load_eigenbasis`.
    """
    items = mesh_files(meshes) if isinstance(meshes, (str, Path)) else list(meshes)
    folder = str(as_path(cache_dir, "cache_dir"))
    return _run(items, _one_basis, (folder, int(k), element), executor, progress, "eigenbases")
