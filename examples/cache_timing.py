"""What a cache hit saves: build against load of the same operator.

python examples/cache_timing.py [--quick] [--subdivisions 4]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import trimesh

from torch_lbo.cache import cached_operator


def main(argv: list[str] | None = None) -> float:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subdivisions", type=int, default=4, help="icosphere subdivisions (4: 2,562 vertices)")
    ap.add_argument("--quick", action="store_true", help="a small sphere (subdivisions 2), for the test suite")
    args = ap.parse_args(argv)
    m = trimesh.creation.icosphere(subdivisions=2 if args.quick else args.subdivisions)
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        op = cached_operator(m.vertices, m.faces, cache_dir=cache, progress=False)
        miss = time.perf_counter() - t0
        t0 = time.perf_counter()
        cached_operator(m.vertices, m.faces, cache_dir=cache, progress=False)
        hit = time.perf_counter() - t0
    print(
        f"{len(m.vertices):,} vertices, {op.nnz:,} entries: build + save {miss:.2f} s, cache hit {hit:.3f} s ({miss / hit:.0f}x)"
    )
    return miss / hit


if __name__ == "__main__":
    main()
