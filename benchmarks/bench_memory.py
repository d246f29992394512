"""Peak build memory against the operator's memory at rest, one build per fresh process.

    python benchmarks/bench_memory.py [--subdivisions 6] [--geodesic euclidean exact] [--preset unstructured]
                                      [--variant plain symmetric quartic]

For each configuration a child process builds one operator (every row, ``workers=1`` so that all
the work is in the process measured) on an icosphere of radius 1 and reports:

- at rest: bytes of the stored buffers (CSR indices, values, t, r, mass, ...) per stored entry;
- peak: the rise of the process's peak resident memory (VmHWM, reset just before the build)
  over its resident memory just before, per stored entry, and its ratio to the at-rest bytes.

The mesh, the KD-tree and the per-mesh arrays of the geodesic backend are O(V) and count in the
peak: choose meshes where nnz dominates (mean ball >> 10 vertices) to read the per-entry cost.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, sys
import numpy as np, torch, trimesh
from torch_lbo import LocalizedLBO

def rss(field):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024

sub, geodesic, preset, dtype = int(sys.argv[1]), sys.argv[2], sys.argv[3], getattr(torch, sys.argv[4])
extra = json.loads(sys.argv[5])
m = trimesh.creation.icosphere(subdivisions=sub)
v, f = np.asarray(m.vertices), np.asarray(m.faces)
small = trimesh.creation.icosphere(subdivisions=1)
LocalizedLBO(small.vertices, small.faces, geodesic=geodesic, progress=False)  # imports, lazy module state
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # reset VmHWM to the current RSS
before = rss("VmRSS")
op = LocalizedLBO(v, f, geodesic=geodesic, preset=preset, dtype=dtype, workers=1, progress=False, **extra)
peak = rss("VmHWM") - before
def nbytes(b):
    if b.layout == torch.sparse_coo:  # numel() of a sparse tensor is its dense size
        return nbytes(b._indices()) + nbytes(b._values())
    return b.numel() * b.element_size()

at_rest = sum(nbytes(b) for b in op.buffers())
print(json.dumps({"vertices": len(v), "nnz": op.nnz, "peak": peak, "at_rest": at_rest,
                  "seconds": op.build_seconds}))
"""


VARIANTS = {"plain": {}, "symmetric": {"symmetric": True}, "quartic": {"correction": "quartic"}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subdivisions", type=int, nargs="+", default=[6])
    ap.add_argument("--geodesic", nargs="+", default=["euclidean"])
    ap.add_argument("--preset", nargs="+", default=["unstructured"])
    ap.add_argument("--dtype", nargs="+", default=["float64", "float32"])
    ap.add_argument("--variant", nargs="+", default=["plain"], choices=list(VARIANTS))
    args = ap.parse_args()
    print("| vertices | variant | geodesic | preset | dtype | nonzeros | at rest B/entry | peak B/entry | peak / at rest | build s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for sub in args.subdivisions:
        for geodesic in args.geodesic:
            for preset in args.preset:
                for dtype, variant in [(d, x) for x in args.variant for d in args.dtype]:
                    cmd = [sys.executable, "-c", CHILD, str(sub), geodesic, preset, dtype, json.dumps(VARIANTS[variant])]
                    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
                    r = json.loads(out.strip().splitlines()[-1])
                    nnz = r["nnz"]
                    print(f"| {r['vertices']:,} | {variant} | {geodesic} | {preset} | {dtype} | {nnz:,} | "
                          f"{r['at_rest'] / nnz:.1f} | {r['peak'] / nnz:.1f} | {r['peak'] / r['at_rest']:.2f} | "
                          f"{r['seconds']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
