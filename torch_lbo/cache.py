"""The cache: a built :class:`torch_lbo.LocalizedLBO` per (mesh, options), and an eigenbasis per
(mesh, k, element), on disk.

Files are keyed by :func:`torch_lbo.storage.persistence.cache_key` (a content hash of the mesh, every
option that changes the result and the library version) and written atomically.
"""

from __future__ import annotations

import logging
import os
import pickle
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from .fem.nodes import NODES_REVISION
from .mesh.checks import as_path
from .methods import BuildOptions
from .module import LocalizedLBO, TangentGradient
from .spectral import Eigenbasis, eigs
from .storage.persistence import atomic_save, cache_key

__all__ = [
    "cache_path",
    "cached_eigenbasis",
    "cached_gradient",
    "cached_operator",
    "default_cache_dir",
    "eigenbasis_path",
    "gradient_path",
    "load_eigenbasis",
]


log = logging.getLogger(__name__)


def default_cache_dir() -> Path:
    """``$TORCH_LBO_CACHE``, else ``~/.cache/torch_lbo`` (``~`` and variables in either expanded)."""
    return as_path(os.environ.get("TORCH_LBO_CACHE") or "~/.cache/torch_lbo", "TORCH_LBO_CACHE")


def _folder(cache_dir: str | Path | None) -> Path:
    """The cache folder: ``cache_dir`` with ``~`` and environment variables expanded, or the default."""
    return as_path(cache_dir, "cache_dir") if cache_dir is not None else default_cache_dir()


def _load_or_build(
    path: Path, load: Callable[[Path], Any], build: Callable[[], Any], save: Callable[[Any, Path], None]
):
    """The cache's one rule: ``load(path)`` on a hit; on a miss, or a corrupt or foreign file
    (``load`` raises ValueError: logged), ``build()`` and ``save(result, path)`` (atomically)."""
    if path.is_file():
        try:
            found = load(path)
            log.info("cache hit: %s", path.name)
            return found
        except ValueError as exc:
            log.warning("ignoring a bad cache file (%s); rebuilding", exc)
    result = build()
    save(result, path)
    return result


def _save_module(module: Any, path: Path) -> None:
    module.save(path)


def cache_path(vertices: Any, faces: Any, cache_dir: str | Path | None = None, **options: Any) -> Path:
    """Where the operator of this mesh and these options (the keywords of LocalizedLBO) lives in the cache.

    The key holds the method and the options that change its result, with the method's defaults
    filled in: ``method="eq14"`` and the deprecated ``correction=None`` share a file.
    """
    folder = _folder(cache_dir)
    with warnings.catch_warnings():  # the deprecation warnings come once, from the build
        warnings.simplefilter("ignore", DeprecationWarning)
        fields = BuildOptions.create(**options).cache_fields()
    return folder / f"{cache_key(vertices, faces, fields)}.pt"


def cached_operator(vertices: Any, faces: Any, *, cache_dir: str | Path | None = None, **options: Any) -> LocalizedLBO:
    """A :class:`torch_lbo.LocalizedLBO` from the cache, built and stored on a miss.

    A corrupt or mismatched cache file is logged, rebuilt and overwritten.
    """
    path = cache_path(vertices, faces, cache_dir, **options)
    return _load_or_build(path, LocalizedLBO.load, lambda: LocalizedLBO(vertices, faces, **options), _save_module)


def eigenbasis_path(
    vertices: Any, faces: Any, k: int, cache_dir: str | Path | None = None, element: str = "p2"
) -> Path:
    """Where :func:`cached_eigenbasis` keeps the basis of this mesh, k and element."""
    fields = {"eigenbasis": element, "k": int(k)}
    if element == "p2":  # a basis cached with other edge nodes is solved again
        fields["nodes"] = NODES_REVISION
    return _folder(cache_dir) / f"basis-{cache_key(vertices, faces, fields)}.pt"


def load_eigenbasis(path: str | Path) -> Eigenbasis:
    """The :class:`torch_lbo.spectral.Eigenbasis` in a file written by :func:`cached_eigenbasis`
    (or :func:`torch_lbo.datasets.precompute_eigenbases`); ValueError on a corrupt or foreign file."""
    try:
        record = torch.load(as_path(path), map_location="cpu", weights_only=True)
        tensors = [record[n] for n in Eigenbasis.TENSORS]
        return Eigenbasis(*tensors, bool(record["certified"]), str(record["element"]))
    except (OSError, RuntimeError, KeyError, TypeError, EOFError, pickle.UnpicklingError) as exc:
        raise ValueError(f"{str(path)!r} is not an eigenbasis file ({type(exc).__name__}: {exc})") from exc


def cached_eigenbasis(
    vertices: Any, faces: Any, k: int, *, cache_dir: str | Path | None = None, element: str = "p2"
) -> Eigenbasis:
    """:func:`torch_lbo.spectral.eigs` ``(vertices, faces, k=k, element=element)`` from the cache,
    solved and stored on a miss (a corrupt file is logged and rewritten)."""
    path = eigenbasis_path(vertices, faces, k, cache_dir, element)
    return _load_or_build(path, load_eigenbasis, lambda: eigs(vertices, faces, k=k, element=element), _save_basis)


def _save_basis(basis: Eigenbasis, path: Path) -> None:
    record = {n: getattr(basis, n) for n in Eigenbasis.TENSORS}
    record.update(certified=basis.certified, element=basis.element)
    atomic_save(record, path)


def gradient_path(vertices: Any, faces: Any, cache_dir: str | Path | None = None, order: int = 4) -> Path:
    """Where :func:`cached_gradient` keeps the tangent gradient of this mesh and order."""
    return _folder(cache_dir) / f"grad-{cache_key(vertices, faces, {'gradient': 'fit', 'order': int(order)})}.pt"


def cached_gradient(
    vertices: Any, faces: Any, *, cache_dir: str | Path | None = None, order: int = 4
) -> TangentGradient:
    """:class:`torch_lbo.TangentGradient` ``(vertices, faces, order=order)`` from the cache, built and
    stored (atomically) on a miss; a corrupt file is logged and rebuilt."""
    path = gradient_path(vertices, faces, cache_dir, order)
    return _load_or_build(
        path, TangentGradient.load, lambda: TangentGradient(vertices, faces, order=order), _save_module
    )
