"""Precompute what a learning pipeline needs per mesh (operators, eigenbases) for a dataset, on a
process pool, any ``concurrent.futures.Executor`` or a ``dask.distributed`` cluster.

:func:`precompute` runs one task per mesh that loads the mesh once and fetches each product of
:data:`PRODUCTS` (name -> where its file lives, the ``cached_*`` function of :mod:`torch_lbo.cache`
that computes and saves it on a miss); :func:`precompute_operators` and
:func:`precompute_eigenbases` are its one-product forms. Every file is written atomically
(:func:`torch_lbo.storage.persistence.atomic_save`), so the work is resumable: a run that is
interrupted, or loses a worker, keeps every file it finished, no reader ever sees a half-written
file, and a rerun computes only what is missing. A task receives a file path or the mesh's arrays
and builds with ``workers=1`` (the parallelism is across meshes). ``executor=`` takes a
``distributed.Client`` (extra ``dask``: ``pip install 'torch-lbo[dask]'``) or ``"dask"`` (a
Client of its own, on ``DASK_SCHEDULER_ADDRESS`` or a local cluster); ``cache_dir`` must then be
a folder every worker sees (docs/datasets.md).
"""

from __future__ import annotations

import logging
import sys
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from concurrent.futures import as_completed as futures_completed
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

from .cache import cache_path, cached_eigenbasis, cached_gradient, cached_operator, eigenbasis_path, gradient_path
from .mesh.checks import as_numpy, as_path, mesh_arrays
from .mesh.loading import load_mesh
from .methods import BuildOptions
from .progress import progress_bar
from .storage.persistence import remove_stale_temporaries

__all__ = ["PRODUCTS", "Product", "mesh_files", "precompute", "precompute_eigenbases", "precompute_operators"]

log = logging.getLogger(__name__)

_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")
_DASK_HINT = "pip install 'torch-lbo[dask]'"


def _check_operator(params: dict[str, Any]) -> None:
    with warnings.catch_warnings():  # deprecations are warned once, by the build
        warnings.simplefilter("ignore", DeprecationWarning)
        BuildOptions.create(**params)


def _check_eigenbasis(params: dict[str, Any]) -> None:
    if set(params) - {"k", "element"} or "k" not in params:
        raise ValueError(f"eigenbasis parameters are k (required) and element, got {sorted(params)}")
    if int(params["k"]) < 1 or params["element"] not in ("p1", "p2"):
        raise ValueError(f"eigenbasis needs k >= 1 and element 'p1' or 'p2', got {params}")


def _check_gradient(params: dict[str, Any]) -> None:
    if set(params) - {"order"} or params["order"] not in (2, 3, 4, 5, 6):
        raise ValueError(f"gradient parameters are order (2..6), got {params}")


class Product(NamedTuple):
    """What :func:`precompute` caches per mesh: ``path(v, f, cache_dir=..., **params)`` is its file,
    ``cached(v, f, cache_dir=..., **params)`` computes and saves it atomically on a miss (and loads
    it on a hit); ``defaults`` fill the parameters; ``check(params)`` refuses bad ones before any
    task is sent."""

    path: Callable[..., Path]
    cached: Callable[..., Any]
    defaults: Mapping[str, Any] = {}
    check: Callable[[dict[str, Any]], None] | None = None


#: The products :func:`precompute` knows, by keyword. Adding one is one line here (its path and
#: ``cached_*`` function in :mod:`torch_lbo.cache`).
PRODUCTS: dict[str, Product] = {
    "operator": Product(cache_path, cached_operator, {"workers": 1, "progress": False}, _check_operator),
    "eigenbasis": Product(eigenbasis_path, cached_eigenbasis, {"element": "p2"}, _check_eigenbasis),
    "gradient": Product(gradient_path, cached_gradient, {"order": 4}, _check_gradient),
}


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


def _payload(item: Any) -> Any:
    """What a task receives for a mesh: its file path as a string, or its two arrays (NumPy)."""
    if isinstance(item, (str, Path)):
        return str(as_path(item, "meshes").absolute())  # workers may run in another folder
    v, f = item if isinstance(item, (tuple, list)) and len(item) == 2 else mesh_arrays(item)
    return as_numpy(v, "vertices"), as_numpy(f, "faces")


def _mesh_task(item: Any, cache_dir: str, jobs: tuple[tuple[str, dict[str, Any]], ...]) -> list[str]:
    """One mesh: load it once, then fetch (compute and save on a miss) each (product, parameters)."""
    v, f = load_mesh(item) if isinstance(item, str) else item
    paths = []
    for name, params in jobs:
        product = PRODUCTS[name]
        product.cached(v, f, cache_dir=cache_dir, **params)
        paths.append(str(product.path(v, f, cache_dir=cache_dir, **params)))
    return paths


def _dask_client_class() -> type | None:
    """``distributed.Client``, or None when dask.distributed was never imported (then nothing is a
    Client, and checking costs no import)."""
    module = sys.modules.get("distributed")
    return getattr(module, "Client", None)


@contextmanager
def _pool(executor: Any) -> Iterator[tuple[Callable, Callable, Callable]]:
    """(submit, as_completed, cancel) of ``executor``; the pool or Client made here is closed after."""
    if executor is None or isinstance(executor, str):
        if executor is None:
            own = ProcessPoolExecutor()
        elif executor == "dask":
            try:
                from distributed import Client
            except ImportError as exc:
                raise ImportError(f'executor="dask" needs dask.distributed: {_DASK_HINT}') from exc
            own = Client()  # DASK_SCHEDULER_ADDRESS / the dask config's scheduler, else a local cluster
        else:
            raise ValueError(f'`executor` as a string must be "dask", got {executor!r}')
        try:
            with _pool(own) as calls:
                yield calls
        finally:
            if isinstance(own, Executor):
                own.shutdown(wait=True, cancel_futures=True)
            else:
                own.close()
        return
    client_class = _dask_client_class()
    if client_class is not None and isinstance(executor, client_class):
        from distributed import as_completed as dask_completed

        # pure=False: a rerun is always run again (the cache, not dask's memory, says what is done)
        yield partial(executor.submit, pure=False), dask_completed, executor.cancel
    elif isinstance(executor, Executor):
        yield executor.submit, futures_completed, lambda futures: [f.cancel() for f in futures]
    else:
        raise TypeError(
            "`executor` must be None (a process pool), a concurrent.futures.Executor, a "
            f'dask.distributed Client or "dask" ({_DASK_HINT}), got {type(executor).__name__}'
        )


def _run(items: list, task: Callable, args: tuple, executor: Any, progress: bool | None, what: str) -> list:
    """``task(item, *args)`` for every item on the executor, results in input order.

    Every task runs to its end, even after another fails (a lost worker, a bad mesh), so a failed
    run keeps all it could do; then the first failure is raised, the others logged.
    """
    out: list = [None] * len(items)
    failed: list[tuple[int, BaseException]] = []
    with _pool(executor) as (submit, completed, cancel):
        futures = {submit(task, item, *args): k for k, item in enumerate(items)}
        try:
            with progress_bar(len(items), what, progress, unit="mesh", auto_min=1) as bar:
                for fut in completed(list(futures)):
                    try:
                        out[futures[fut]] = fut.result()
                    except Exception as exc:
                        failed.append((futures[fut], exc))
                        log.warning(
                            "precompute %s: mesh #%d failed: %s: %s", what, futures[fut], type(exc).__name__, exc
                        )
                    bar.update(1)
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:  # interrupted (e.g. KeyboardInterrupt): what has not started never will
                cancel(pending)
    if failed:
        first, exc = min(failed, key=lambda pair: pair[0])
        log.error(
            "precompute %s: %d of %d meshes failed (first: #%d, %r); the files of the others are kept and "
            "a rerun computes only what is missing",
            what,
            len(failed),
            len(items),
            first,
            items[first] if isinstance(items[first], str) else "arrays",
        )
        raise exc
    log.info("precompute %s: %d meshes", what, len(items))
    return out


def _jobs(products: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(name, parameters) per file to make, product defaults filled in and checked."""
    unknown = sorted(set(products) - set(PRODUCTS))
    if unknown or not products:
        raise ValueError(f"precompute products are keywords among {sorted(PRODUCTS)}, got {sorted(products)}")
    jobs = []
    for name, given in products.items():
        for params in [given] if isinstance(given, Mapping) else list(given):
            full = {**PRODUCTS[name].defaults, **params}
            if PRODUCTS[name].check is not None:
                PRODUCTS[name].check(full)
            jobs.append((name, full))
    return jobs


def precompute(
    meshes: str | Path | Sequence[Any] | Iterable[Any],
    cache_dir: str | Path,
    *,
    executor: Any = None,
    progress: bool | None = None,
    **products: Mapping[str, Any] | Sequence[Mapping[str, Any]],
) -> list[dict[str, Path | list[Path]]]:
    """Cache every product of every mesh: one task per mesh, which loads it once.

    Parameters
    ----------
    meshes : a directory, or a list of file paths, (vertices, faces) pairs and/or mesh objects
    cache_dir : where the files go (one per mesh and product parameters); on a cluster, a folder
        every worker sees
    executor : None (a process pool over all cores), any ``concurrent.futures.Executor``, a
        ``dask.distributed.Client``, or ``"dask"`` (a Client made and closed here)
    progress : tqdm bar over meshes (True, False, or None: shown for one mesh or more)
    **products : a keyword of :data:`PRODUCTS` each, with its parameters (a dict, or a list of
        dicts for several files): ``operator={...}`` the options of :class:`torch_lbo.LocalizedLBO`,
        ``eigenbasis={"k": 32, "element": "p2"}`` those of :func:`torch_lbo.cache.cached_eigenbasis`,
        ``gradient={}`` (or ``{"order": 4}``) the tangent gradient (:func:`torch_lbo.cache.cached_gradient`)

    Returns
    -------
    per mesh, in input order, a dict product name -> its file (a list of files for a list of
    parameters).

    Temporary files that killed writers left in ``cache_dir`` over an hour ago are deleted first.
    """
    jobs = _jobs(products)
    items = mesh_files(meshes) if isinstance(meshes, (str, Path)) else list(meshes)
    folder = as_path(cache_dir, "cache_dir").absolute()
    remove_stale_temporaries(folder)
    payloads = [_payload(item) for item in items]
    results = _run(payloads, _mesh_task, (str(folder), tuple(jobs)), executor, progress, "+".join(products))
    out = []
    for paths in results:
        files = iter(Path(p) for p in paths)
        out.append(
            {n: next(files) if isinstance(g, Mapping) else [next(files) for _ in g] for n, g in products.items()}
        )
    return out


def precompute_operators(
    meshes: str | Path | Sequence[Any] | Iterable[Any],
    cache_dir: str | Path,
    *,
    executor: Any = None,
    progress: bool | None = None,
    **options: Any,
) -> list[Path]:
    """Build (or find in the cache) the operator of every mesh: :func:`precompute` with
    ``operator=options``.

    Parameters
    ----------
    meshes : a directory, or a list of file paths and/or (vertices, faces) pairs
    cache_dir : where the operator files go (one per mesh and option set)
    executor : as :func:`precompute`: default a process pool over all cores (each build then runs
        with ``workers=1``, the parallelism being across meshes), any
        ``concurrent.futures.Executor``, a ``dask.distributed.Client`` or ``"dask"``
    progress : tqdm bar over meshes (True, False, or None: shown for one mesh or more)
    **options : options of :class:`torch_lbo.LocalizedLBO` (``method="intrinsic-delaunay"`` for
        the operator of the explicit diffusions and energies)

    Returns
    -------
    list of Path, the operator file of each mesh, in input order; load one with
    ``LocalizedLBO.load(path)``.
    """
    found = precompute(meshes, cache_dir, executor=executor, progress=progress, operator=options)
    return [entry["operator"] for entry in found]


def precompute_eigenbases(
    meshes: str | Path | Sequence[Any] | Iterable[Any],
    cache_dir: str | Path,
    k: int,
    *,
    element: str = "p2",
    executor: Any = None,
    progress: bool | None = None,
) -> list[Path]:
    """Solve (or find in the cache) the eigenbasis of every mesh: :func:`torch_lbo.spectral.eigs`
    ``(V, F, k=k, element=element)``, the high-order basis by default, for the spectral layers and
    descriptors. Arguments as :func:`precompute_operators`; load a file with
    :func:`torch_lbo.cache.load_eigenbasis`.
    """
    found = precompute(
        meshes, cache_dir, executor=executor, progress=progress, eigenbasis={"k": int(k), "element": element}
    )
    return [entry["eigenbasis"] for entry in found]
