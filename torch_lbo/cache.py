"""The operator cache: a built :class:`torch_lbo.LocalizedLBO` per (mesh, options), on disk.

Files are keyed by :func:`torch_lbo.persistence.cache_key` (a content hash of the mesh, every
option that changes the result and the library version) and written atomically.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from .module import LocalizedLBO
from .persistence import cache_key

__all__ = ["cache_path", "cached_operator", "default_cache_dir"]

log = logging.getLogger(__name__)


def default_cache_dir() -> Path:
    """``$TORCH_LBO_CACHE``, else ``~/.cache/torch_lbo``."""
    return Path(os.environ.get("TORCH_LBO_CACHE", Path.home() / ".cache" / "torch_lbo"))


def cache_path(vertices: Any, faces: Any, cache_dir: str | Path | None = None, **options: Any) -> Path:
    """Where the operator of this mesh and these options lives in the cache."""
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return folder / f"{cache_key(vertices, faces, options)}.pt"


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
