"""Apply (forward + backward) of the default operator against a cotangent CSR apply, same run.

    python benchmarks/bench_apply_default.py [--subdivisions 7] [--channels 16] [--threads 1]
        [--repeats 7] [--dtype float32]

On an icosphere (subdivision 7: 163,842 vertices) builds the default operator (the local fit,
28 entries per row) and robust-laplacian's cotangent matrix M^-1 L (7 entries per row), the
latter as the same int32 CSR pair with the same :func:`torch_lbo.storage.sparse_apply.csr_matmul`, and
times ``y = op(x); y.sum().backward()`` on (V, C) features: median of ``--repeats`` after a
warm-up (the first backward builds the stored transpose). Prints the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import scipy.sparse as sp
import torch
import trimesh

from torch_lbo import LocalizedLBO
from torch_lbo.storage.sparse_apply import CSRPair, csr_matmul, csr_tensor

DTYPES = {"float32": torch.float32, "float64": torch.float64}


def fwd_bwd_seconds(apply, x: torch.Tensor, repeats: int) -> float:
    times = []
    for i in range(repeats + 1):
        x.grad = None
        t0 = time.perf_counter()
        apply(x).sum().backward()
        if i:  # the first is the warm-up
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subdivisions", type=int, default=7)
    ap.add_argument("--channels", type=int, nargs="+", default=[16])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--dtype", choices=sorted(DTYPES), default="float32")
    args = ap.parse_args()
    import robust_laplacian

    torch.set_num_threads(args.threads)
    dtype = DTYPES[args.dtype]
    m = trimesh.creation.icosphere(subdivisions=args.subdivisions)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    op = LocalizedLBO(v, f, dtype=dtype, progress=False)
    lap, mass = robust_laplacian.mesh_laplacian(v, f)
    cot = sp.csr_matrix(-sp.diags(1 / mass.diagonal()) @ lap)
    cot.sort_indices()
    pair = CSRPair(
        csr_tensor(
            torch.from_numpy(cot.indptr.astype(np.int32)),
            torch.from_numpy(cot.indices.astype(np.int32)),
            torch.from_numpy(cot.data).to(dtype),
            cot.shape,
        )
    )
    print(
        f"V={len(v):,}, {args.dtype}, threads {torch.get_num_threads()}, entries/row: default "
        f"{op.nnz / len(v):.1f}, cotan {cot.nnz / len(v):.1f}"
    )
    print("| channels | default fwd+bwd | cotan CSR fwd+bwd | ratio |")
    print("|---|---|---|---|")
    for c in args.channels:
        x = torch.randn(len(v), c, dtype=dtype, generator=torch.Generator().manual_seed(c)).requires_grad_()
        t_cot = fwd_bwd_seconds(lambda y: csr_matmul(pair, y), x, args.repeats)
        t_op = fwd_bwd_seconds(op, x, args.repeats)
        print(f"| {c} | {t_op * 1e3:.1f} ms | {t_cot * 1e3:.1f} ms | {t_op / t_cot:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
