"""The ball type every geodesic backend returns, and the packing of per-task results into it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..memory import release_freed_memory

__all__ = ["Chunk", "TruncatedBalls", "csr_gather", "keep_sorted", "pack", "pack_chunk"]


@dataclass
class TruncatedBalls:
    """The balls V_r(x) of a set of sources, in CSR layout (12 bytes per entry).

    Attributes
    ----------
    indptr : (S+1,) int64
        Row ``i`` (source ``sources[i]``) owns ``indices[indptr[i]:indptr[i+1]]``.
    indices : (nnz,) int32
        Vertex indices p of the ball, sorted within each row; the source itself is included.
        int32 (meshes have fewer than 2**31 vertices): it becomes the operator's CSR column array.
    distances : (nnz,) float64 (or float32 when asked for)
        d(p, x), in the units of the vertices.
    """

    indptr: np.ndarray
    indices: np.ndarray
    distances: np.ndarray

    @property
    def sizes(self) -> np.ndarray:
        """Number of vertices in each ball, shape (S,)."""
        return np.diff(self.indptr)

    def row_index(self) -> np.ndarray:
        """Position of each entry's row, shape (nnz,) int64 (8 bytes per entry: use sparingly)."""
        return np.repeat(np.arange(len(self.indptr) - 1, dtype=np.int64), self.sizes)


#: The balls of a set of sources packed together: (positions (k,) int64 of the sources in the
#: build's order, sizes (k,) int64, indices int32, distances).
Chunk = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

# Bytes of chunks copied and dropped between two returns of freed heap memory to the system.
_TRIM_BYTES = 8 << 20


def pack_chunk(
    positions: np.ndarray, balls: list[tuple[np.ndarray, np.ndarray]], distance_dtype: type = np.float64
) -> Chunk:
    """Pack per-source (columns, distances) pairs into one :data:`Chunk`."""
    sizes = np.array([len(c) for c, _ in balls], dtype=np.int64)
    if not balls:
        return positions, sizes, np.zeros(0, np.int32), np.zeros(0, distance_dtype)
    indices = np.concatenate([c for c, _ in balls]).astype(np.int32, copy=False)
    distances = np.concatenate([d for _, d in balls]).astype(distance_dtype, copy=False)
    return positions, sizes, indices, distances


def pack(chunks: list[Chunk], n_sources: int) -> TruncatedBalls:
    """Scatter chunks into one CSR in source order, freeing each chunk once copied.

    The output is allocated once at its final size and every chunk is dropped from ``chunks`` as
    soon as it is copied, so the peak is the final arrays plus one chunk, not twice the final.
    """
    sizes = np.zeros(n_sources, dtype=np.int64)
    for pos, size, _, _ in chunks:
        sizes[pos] = size
    indptr = np.zeros(n_sources + 1, dtype=np.int64)
    np.cumsum(sizes, out=indptr[1:])
    nnz = int(indptr[-1])
    indices = np.empty(nnz, dtype=np.int32)
    distances = np.empty(nnz, dtype=chunks[0][3].dtype if chunks else np.float64)
    freed = 0
    for i in range(len(chunks)):
        pos, _, idx, dist = chunks[i]
        if len(pos) and np.all(np.diff(pos) == 1):  # consecutive rows: one slice
            lo, hi = indptr[pos[0]], indptr[pos[-1] + 1]
            indices[lo:hi], distances[lo:hi] = idx, dist
        else:
            dest = csr_gather(indptr, pos)
            indices[dest], distances[dest] = idx, dist
        freed += idx.nbytes + dist.nbytes
        chunks[i] = idx = dist = None  # type: ignore[call-overload]
        if freed > _TRIM_BYTES:
            # Chunks are small enough for malloc's heap, whose freed pages stay resident; hand
            # them back so that the copy does not hold both the chunks and the final arrays.
            release_freed_memory()
            freed = 0
    release_freed_memory()
    return TruncatedBalls(indptr, indices, distances)


def keep_sorted(cols: np.ndarray, d: np.ndarray, radius: float, source: int) -> tuple[np.ndarray, np.ndarray]:
    """The entries with d <= radius, sorted by column, the source at distance exactly 0."""
    keep = d <= radius
    cols, d = cols[keep], d[keep]
    order = np.argsort(cols, kind="stable")
    cols, d = cols[order], d[order]
    # The source is at distance exactly 0 whatever rounding the backend did.
    d = np.where(cols == source, 0.0, d)
    return cols, d


def csr_gather(indptr: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Positions of the entries of the given CSR rows, concatenated (vectorised slicing)."""
    starts = indptr[rows]
    lengths = indptr[rows + 1] - starts
    offsets = np.repeat(starts - np.cumsum(lengths) + lengths, lengths)
    return offsets + np.arange(lengths.sum())
