"""Peak build memory against the operator's memory at rest, one build per fresh process.

    python benchmarks/bench_memory.py [--mesh icosphere|torus] [--sizes 40000] [--geodesic euclidean exact]
        [--preset unstructured] [--variant plain symmetric quartic] [--workers 1]

For each configuration a child process builds one operator (every row; ``--workers 1`` by
default so that all the work is in the process measured) on the meshes of bench_build.py and
reports:

- at rest: bytes of the stored buffers (CSR indices, values, t, r, mass, ...) per stored entry;
- peak: the rise of the process's peak resident memory (VmHWM, reset just before the build)
  over its resident memory just before, per stored entry, and its ratio to the at-rest bytes;
- with workers > 1, also the largest peak resident memory of a worker process (forked: most of
  it is pages shared with the parent).

The mesh, the KD-tree and the per-mesh arrays of the geodesic backend are O(V) and count in the
peak: choose meshes where nnz dominates (mean ball >> 10 vertices) to read the per-entry cost.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, resource, sys
import numpy as np, torch, trimesh
from torch_lbo import LocalizedLBO
sys.path.insert(0, sys.argv[7])
from bench_build import make_mesh

def rss(field):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024

kind, size = sys.argv[1].split(":")
geodesic, preset, dtype = sys.argv[2], sys.argv[3], getattr(torch, sys.argv[4])
extra, workers = json.loads(sys.argv[5]), int(sys.argv[6])
v, f = make_mesh(kind, int(size))
small = trimesh.creation.icosphere(subdivisions=1)
kernel = {} if geodesic == "-" else {"geodesic": geodesic, "preset": preset}  # "-": the default operator
LocalizedLBO(small.vertices, small.faces, progress=False, **kernel, **extra)  # imports, lazy state, kernels
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # reset VmHWM to the current RSS
before = rss("VmRSS")
# the guard is what the figures calibrate: do not let it refuse the measurement
op = LocalizedLBO(v, f, dtype=dtype, workers=workers, progress=False, max_memory=float("inf"), **kernel, **extra)
peak = rss("VmHWM") - before
def nbytes(b):
    if b.layout == torch.sparse_coo:  # numel() of a sparse tensor is its dense size
        return nbytes(b._indices()) + nbytes(b._values())
    return b.numel() * b.element_size()

at_rest = sum(nbytes(b) for b in op.buffers())
child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
print(json.dumps({"vertices": len(v), "nnz": op.nnz, "peak": peak, "at_rest": at_rest,
                  "seconds": op.build_seconds, "worker_peak": child}))
"""


VARIANTS = {"plain": {}, "symmetric": {"symmetric": True}, "quartic": {"method": "eq14-quartic"}}
#: the default operator (local fit): no kernel option, so --geodesic / --preset do not apply
FIT_VARIANTS = {"fit": {}, "fit-order2": {"order": 2}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", choices=["icosphere", "torus"], default="icosphere")
    ap.add_argument("--sizes", type=int, nargs="+", default=[40_000])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--geodesic", nargs="+", default=["euclidean"])
    ap.add_argument("--preset", nargs="+", default=["unstructured"])
    ap.add_argument("--dtype", nargs="+", default=["float64", "float32"])
    ap.add_argument("--variant", nargs="+", default=["plain"], choices=list(VARIANTS) + list(FIT_VARIANTS))
    args = ap.parse_args()
    print(
        "| vertices | variant | geodesic | preset | dtype | nonzeros | at rest B/entry | peak B/entry "
        "| peak / at rest | peak GiB | worker peak GiB | build s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    here = str(Path(__file__).resolve().parent)
    for size in args.sizes:
        runs = [(g, p, x) for g in args.geodesic for p in args.preset for x in args.variant if x in VARIANTS]
        runs += [("-", "-", x) for x in args.variant if x in FIT_VARIANTS]
        for geodesic, preset, dtype, variant in [(g, p, d, x) for g, p, x in runs for d in args.dtype]:
            cmd = [
                sys.executable,
                "-c",
                CHILD,
                f"{args.mesh}:{size}",
                geodesic,
                preset,
                dtype,
                json.dumps({**VARIANTS, **FIT_VARIANTS}[variant]),
                str(args.workers),
                here,
            ]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            nnz = r["nnz"]
            print(
                f"| {r['vertices']:,} | {variant} | {geodesic} | {preset} | {dtype} | {nnz:,} | "
                f"{r['at_rest'] / nnz:.1f} | {r['peak'] / nnz:.1f} | {r['peak'] / r['at_rest']:.2f} | "
                f"{r['peak'] / 2**30:.2f} | {r['worker_peak'] / 2**30:.2f} | {r['seconds']:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
