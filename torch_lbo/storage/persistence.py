"""Saving and loading built operators, and the content hash the cache keys files by.

A file holds a versioned record (format name and version, library version, the operator's
``state_dict``: its buffers and, as extra state, its plain attributes) written atomically: to a
temporary file in the same folder, flushed to disk, then renamed over the target, so a crash
mid-write never leaves a half file that a later load would read (a process killed mid-write leaves
its ``<name>.<random>.tmp``, which no reader opens; :func:`remove_stale_temporaries` clears old
ones). Files of format 2 (before
the symmetric stiffness was stored as CSR values) are converted on reading. This module knows
state dicts, not modules: :meth:`torch_lbo.LocalizedLBO.load` turns the state into an operator,
and :mod:`torch_lbo.cache` keys files by :func:`cache_key`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._version import __version__
from ..mesh.checks import as_path, check_mesh

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "READABLE_VERSIONS",
    "atomic_save",
    "cache_key",
    "read_state",
    "remove_stale_temporaries",
    "write_state",
]

log = logging.getLogger(__name__)

FORMAT = "torch_lbo.LocalizedLBO"
#: Bumped whenever the stored record changes meaning. 3: the record is the module's state_dict.
FORMAT_VERSION = 3
#: Versions this library reads (2 is converted on reading); others are refused, naming the version.
READABLE_VERSIONS = (2, 3)


def atomic_save(obj: Any, path: Path) -> None:
    """``torch.save(obj)`` to ``path`` through a temporary file and a rename: a reader never sees
    a partial file, and an interrupted write leaves none behind."""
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


# atomic_save's temporary files: mkstemp's <target name>.<8 random characters>.tmp
_TEMPORARY = re.compile(r"^.+\.[A-Za-z0-9_]{8}\.tmp$")


def remove_stale_temporaries(folder: str | Path, max_age: float = 3600.0) -> int:
    """Delete the temporary files of :func:`atomic_save` in ``folder`` (not below it) older than
    ``max_age`` seconds: what processes killed mid-write left. Younger ones may belong to a write
    in progress and are kept. Returns how many were deleted."""
    folder = as_path(folder, "folder")
    if not folder.is_dir():
        return 0
    cutoff, removed = time.time() - max_age, 0
    for entry in folder.iterdir():
        try:
            if _TEMPORARY.match(entry.name) and entry.is_file() and entry.stat().st_mtime < cutoff:
                entry.unlink()
                removed += 1
        except FileNotFoundError:  # another run removed it, or its write just finished
            continue
    if removed:
        log.info("removed %d stale temporary file(s) from %s", removed, folder)
    return removed


def write_state(state: dict[str, Any], path: str | Path) -> None:
    """Write an operator's ``state_dict`` to ``path`` atomically (tensors moved to the CPU; ``~`` and
    environment variables in ``path`` are expanded)."""
    record = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "library_version": __version__,
        "state": {k: (v.detach().cpu() if isinstance(v, torch.Tensor) else v) for k, v in state.items()},
    }
    atomic_save(record, as_path(path))


def _state_from_version2(record: dict[str, Any]) -> dict[str, Any]:
    """The state dict of a format-2 record (buffers with W as COO and M, ball sizes, attributes)."""
    buffers = dict(record["buffers"])
    buffers.pop("M", None)
    w = buffers.pop("W", None)
    if w is not None:
        # W had the operator's pattern, coalesced: its values are in the CSR order of the buffers
        buffers["W_values"] = w.coalesce().values()
    buffers["ball_size"] = record["ball_sizes"].long()
    buffers["_extra_state"] = dict(record["attributes"])
    return buffers


def read_state(path: str | Path) -> dict[str, Any]:
    """The ``state_dict`` stored by :func:`write_state`; clear errors on bad files (``~`` and
    environment variables in ``path`` are expanded)."""
    path = as_path(path)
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
    version = record.get("format_version")
    if version not in READABLE_VERSIONS:
        raise ValueError(
            f"{str(path)!r} has format version {version!r}, this library reads {READABLE_VERSIONS} "
            f"(written by torch_lbo {record.get('library_version')}); build it again"
        )
    return _state_from_version2(record) if version == 2 else dict(record["state"])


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
            return {
                "array": hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest(),
                "dtype": str(x.dtype),
                "shape": list(x.shape),
            }
        if isinstance(x, torch.dtype):
            return str(x)
        return x

    # progress and workers change nothing in the result (bitwise), so they are not part of the key
    relevant = {k: canonical(val) for k, val in sorted(options.items()) if k not in ("progress", "workers")}
    h.update(json.dumps(relevant, sort_keys=True, default=str).encode())
    return h.hexdigest()
