"""Memory estimate and guard: refuse a build that would not fit, before doing any of its work.

The unstructured preset's balls grow under refinement (t ~ d^0.92 shrinks slower than the mesh),
so a fine mesh can ask for 10^9+ stored entries. :func:`check_build_memory` estimates the entries
from a sample of rows and raises :class:`OperatorTooLarge` with the estimate and the knobs.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

import numpy as np
from scipy.spatial import cKDTree

from .methods import METHODS

__all__ = [
    "OperatorTooLarge",
    "available_memory",
    "check_build_memory",
    "estimate_entries",
    "release_freed_memory",
]

# Rows sampled for the estimate: enough for a few percent accuracy on the mean ball size.
_SAMPLE_ROWS = 256


def _load_malloc_trim():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc.malloc_trim
    except (OSError, AttributeError):  # not glibc: nothing to do
        return None


_MALLOC_TRIM = _load_malloc_trim()


def release_freed_memory() -> None:
    """Return the C heap's free pages to the system (glibc ``malloc_trim``; a no-op elsewhere).

    Arrays below glibc's mmap threshold (up to 32 MB) live on the heap, and their pages stay
    resident after they are freed: a build that copies many chunks into one final array would
    otherwise hold both.
    """
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


class OperatorTooLarge(MemoryError):
    """The operator asked for would not fit in the memory allowed (``max_memory``)."""


def available_memory() -> int:
    """Bytes of memory available to new allocations (MemAvailable on Linux)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # not a POSIX system: no guard
        return 1 << 62


def estimate_entries(vertices: np.ndarray, rows: np.ndarray, radii: np.ndarray, symmetric: bool = False) -> float:
    """Upper estimate of the stored entries: Euclidean ball sizes of a sample of rows.

    A geodesic ball lies inside the Euclidean ball of the same radius, so the count is an upper
    bound for every backend but the (too short) heat distances; the symmetric variant's union
    of balls is at most twice the rows' own entries.
    """
    rng = np.random.default_rng(0)
    take = rng.choice(len(rows), min(_SAMPLE_ROWS, len(rows)), replace=False)
    counts = cKDTree(vertices).query_ball_point(vertices[rows[take]], radii[take], return_length=True)
    return float(np.mean(counts)) * len(rows) * (2.0 if symmetric else 1.0)


def check_build_memory(entries: float, max_memory: float | None, method: str = "eq14") -> None:
    """Raise :class:`OperatorTooLarge` when ``entries`` would need more than ``max_memory`` bytes.

    ``max_memory=None`` allows 80% of the memory available now; the bytes per entry are the
    ``bytes_per_entry`` of ``method``'s record in :data:`torch_lbo.METHODS`.
    """
    limit = 0.8 * available_memory() if max_memory is None else float(max_memory)
    need = entries * METHODS[method].bytes_per_entry
    if need > limit:
        raise OperatorTooLarge(
            f"the operator would store ~{entries:.3g} entries and need ~{need / 2**30:.1f} GiB at its peak, "
            f"more than `max_memory` = {limit / 2**30:.1f} GiB. Knobs: build only the rows you need (`rows=`), "
            "a smaller ball (`r=`, or a larger `eta`), a narrower kernel (`preset='regular'` on lattices, "
            "`t=`), or the moment-corrected operator (`method='eq14-quartic'`, balls ~5x smaller); "
            "or raise `max_memory` if the memory is really there"
        )
