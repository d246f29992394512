"""Saving, loading and caching built operators.

A file holds a versioned record (format name and version, library version, the operator's
buffers and attributes) written atomically: to a temporary file in the same folder, flushed to
disk, then renamed over the target, so a crash mid-write never leaves a half file that a later
load would read. The cache keys a file by a content hash of (vertices, faces), every build
option and the library's version.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._version import __version__
from .mesh_checks import check_mesh

__all__ = ["FORMAT", "FORMAT_VERSION", "cache_key", "cached_operator", "load_operator", "save_operator"]

log = logging.getLogger(__name__)

FORMAT = "torch_lbo.LocalizedLBO"
#: Bumped whenever the stored record changes meaning; files of another version are refused.
FORMAT_VERSION = 2

# Plain attributes restored next to the buffers (the buffers are in the state dict).
_ATTRIBUTES = ("n_vertices", "scale", "geodesic", "preset", "all_rows", "build_seconds", "symmetric", "correction")


def _atomic_save(obj: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_operator(op: Any, path: str | Path) -> None:
    """Write ``op`` (a :class:`torch_lbo.LocalizedLBO`) to ``path`` atomically."""
    buffers = {name: b.detach().cpu() for name, b in op.named_buffers()}
    record = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "library_version": __version__,
        "buffers": buffers,
        "ball_sizes": torch.from_numpy(np.asarray(op.ball_sizes)),
        "attributes": {k: getattr(op, k) for k in _ATTRIBUTES},
    }
    _atomic_save(record, Path(path))


def load_operator(cls: type, path: str | Path) -> Any:
    """Read an operator written by :func:`save_operator`; clear errors on bad files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"`path` {str(path)!r} is not a file")
    try:
        record = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated, corrupt or foreign: torch raises many kinds
        raise ValueError(
            f"{str(path)!r} is not a readable torch_lbo operator file (corrupt, truncated or another "
            f"format: {type(exc).__name__}: {exc}); delete it and build the operator again"
        ) from exc
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise ValueError(f"{str(path)!r} is not a torch_lbo operator file (no '{FORMAT}' record)")
    if record.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{str(path)!r} has format version {record.get('format_version')!r}, this library reads "
            f"{FORMAT_VERSION} (written by torch_lbo {record.get('library_version')}); build it again"
        )
    op = cls.__new__(cls)
    torch.nn.Module.__init__(op)
    op._cast = {}
    for name, value in record["buffers"].items():
        op.register_buffer(name, value)
    for name, value in record["attributes"].items():
        setattr(op, name, value)
    op._ball_sizes = record["ball_sizes"].numpy()
    return op


def cache_key(vertices: Any, faces: Any, options: dict[str, Any]) -> str:
    """SHA-256 of the mesh's bytes (float64 vertices, int64 faces), the options and the version."""
    v, f = check_mesh(vertices, faces)
    h = hashlib.sha256()
    h.update(f"torch_lbo {__version__} format {FORMAT_VERSION}\n".encode())
    h.update(np.ascontiguousarray(v).tobytes())
    h.update(np.ascontiguousarray(f).tobytes())

    def canonical(x: Any) -> Any:
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
        if isinstance(x, np.ndarray):
            return {"array": hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest(), "dtype": str(x.dtype),
                    "shape": list(x.shape)}
        if isinstance(x, torch.dtype):
            return str(x)
        return x

    # progress and workers change nothing in the result (bitwise), so they are not part of the key
    relevant = {k: canonical(val) for k, val in sorted(options.items()) if k not in ("progress", "workers")}
    h.update(json.dumps(relevant, sort_keys=True, default=str).encode())
    return h.hexdigest()


def default_cache_dir() -> Path:
    """``$TORCH_LBO_CACHE``, else ``~/.cache/torch_lbo``."""
    return Path(os.environ.get("TORCH_LBO_CACHE", Path.home() / ".cache" / "torch_lbo"))


def cached_operator(vertices: Any, faces: Any, *, cache_dir: str | Path | None = None, **options: Any) -> Any:
    """A :class:`torch_lbo.LocalizedLBO` from the cache, built and stored on a miss.

    A corrupt or mismatched cache file is logged, rebuilt and overwritten.
    """
    from .module import LocalizedLBO

    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = folder / f"{cache_key(vertices, faces, options)}.pt"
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
