"""The operator cache: a built :class:`torch_lbo.LocalizedLBO` per (mesh, options), on disk.

Files are keyed by :func:`torch_lbo.storage.persistence.cache_key` (a content hash of the mesh, every
option that changes the result and the library version) and written atomically.
"""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path
from typing import Any

from .methods import BuildOptions
from .module import LocalizedLBO
from .storage.persistence import cache_key

__all__ = ["cache_path", "cached_operator", "default_cache_dir"]

log = logging.getLogger(__name__)


def default_cache_dir() -> Path:
    """``$TORCH_LBO_CACHE``, else ``~/.cache/torch_lbo``."""
    return Path(os.environ.get("TORCH_LBO_CACHE", Path.home() / ".cache" / "torch_lbo"))


def cache_path(vertices: Any, faces: Any, cache_dir: str | Path | None = None, **options: Any) -> Path:
    """Where the operator of this mesh and these options (the keywords of LocalizedLBO) lives in the cache.

    The key holds the method and the options that change its result, with the method's defaults
    filled in: ``method="eq14"`` and the deprecated ``correction=None`` share a file.
    """
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    with warnings.catch_warnings():  # the deprecation warnings come once, from the build
        warnings.simplefilter("ignore", DeprecationWarning)
        fields = BuildOptions.create(**options).cache_fields()
    return folder / f"{cache_key(vertices, faces, fields)}.pt"


def cached_operator(vertices: Any, faces: Any, *, cache_dir: str | Path | None = None, **options: Any) -> LocalizedLBO:
    """A :class:`torch_lbo.LocalizedLBO` from the cache, built and stored on a miss.

    A corrupt or mismatched cache file is logged, rebuilt and overwritten.
    """
    path = cache_path(vertices, faces, cache_dir, **options)
    if path.is_file():
        try:
            op = LocalizedLBO.load(path)
            log.info("cache hit: %s", path.name)
            return op
        except ValueError as exc:
            log.warning("ignoring a bad cache file (%s); rebuilding", exc)
    op = LocalizedLBO(vertices, faces, **options)
    op.save(path)
    return op
