"""The apply path on a GPU: correctness against the CPU and fwd+bwd time, three kernels, same run.

    python benchmarks/bench_gpu.py [--sizes 100000 1000000] [--channels 16 128]
        [--dtypes float32 float16 bfloat16] [--repeats 20] [--bandwidth GBPS] [--dry-run]

For each mesh (an n x n torus lattice, n = round(sqrt(size))) the library's default operator is
built once on the CPU and moved to the device. Three ways of applying it to (V, C) features, each
forward + backward with respect to the features:

- ``csr``: ``op(f)``, the library's path (CSR buffers through cuSPARSE, the cached transposed CSR
  for the backward; float16/bfloat16 applied in float32);
- ``coo``: COO ``torch.sparse.mm`` with autograd (what the library used on CUDA before);
- ``gather``: dense ``index_select`` / ``index_add`` (the ``torch.compile`` path of
  ``op.compile_ready()``).

Correctness: every kernel's output and gradient against the CPU float64 result (max relative
error). Throughput: the compulsory traffic of one product, nnz (4 + s) + (V + R) C s bytes for
values, columns and the dense input and output (s the element size), twice for fwd+bwd, over the
median time, against the card's bandwidth (``--bandwidth``, else a table of known cards).
``--dry-run`` runs the correctness part on the CPU on a small mesh (the test suite does this).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from torch_lbo import LocalizedLBO
from torch_lbo.experiments import lattice_torus

# peak memory bandwidth in GB/s of cards we may be lent, by name fragment
_BANDWIDTH = {"H200": 4800.0, "H100 SXM": 3350.0, "H100 PCIe": 2000.0, "H100": 3350.0, "A100": 2039.0, "L4": 300.0}


def kernels(op: LocalizedLBO, device: torch.device, dtype: torch.dtype) -> dict:
    """name -> f(x) differentiable in x, for features of ``dtype`` on ``device``."""
    op = op.to(device)
    coo = op.matrix.to(dtype=torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype)
    gather = LocalizedLBO.from_state_dict(op.state_dict()).to(device).compile_ready()

    def coo_apply(x):
        return torch.sparse.mm(coo, x.to(coo.dtype)).to(x.dtype)

    return {"csr": op, "coo": coo_apply, "gather": gather._gather_apply}


def relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.detach().double().cpu(), b.detach()
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-300))


def fwd_bwd_seconds(fn, x: torch.Tensor, grad: torch.Tensor, repeats: int) -> float:
    def once():
        xx = x.detach().requires_grad_(True)
        fn(xx).backward(grad)
        return xx.grad

    once()  # warm-up: casts, the transposed CSR, cuSPARSE handles
    times = []
    for _ in range(repeats):
        if x.is_cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        once()
        if x.is_cuda:
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def card_bandwidth(device: torch.device, given: float | None) -> float | None:
    if given is not None:
        return given
    if device.type != "cuda":
        return None
    name = torch.cuda.get_device_name(device)
    return next((bw for key, bw in _BANDWIDTH.items() if key in name), None)


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--channels", type=int, nargs="+", default=[16, 128])
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float16", "bfloat16"])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--bandwidth", type=float, default=None, help="the card's memory bandwidth in GB/s")
    ap.add_argument("--dry-run", action="store_true", help="correctness only, on the CPU, on a small mesh")
    ap.add_argument("--json", default="", help="write the results here as JSON")
    args = ap.parse_args(argv)
    if args.dry_run:
        device, sizes, channels, repeats = torch.device("cpu"), [900], [4], 1
        dtypes = ["float32", "float64", "bfloat16"]
    else:
        if not torch.cuda.is_available():
            raise SystemExit("no CUDA device: run with --dry-run for the correctness part on the CPU")
        device, sizes, channels, repeats, dtypes = (
            torch.device("cuda"),
            args.sizes,
            args.channels,
            args.repeats,
            args.dtypes,
        )
    bandwidth = card_bandwidth(device, args.bandwidth)
    gen = torch.Generator().manual_seed(0)
    results = []
    print("| V | nnz | C | dtype | kernel | fwd+bwd ms | rel. err out | rel. err grad | GB/s | of card |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for size in sizes:
        n = round(float(np.sqrt(size)))
        v, f = lattice_torus(n, n)
        op = LocalizedLBO(v, f, progress=not args.dry_run)
        for c in channels:
            x64 = torch.randn(len(v), c, generator=gen, dtype=torch.float64)
            g64 = torch.randn(op.shape[0], c, generator=gen, dtype=torch.float64)
            ref_x = x64.clone().requires_grad_(True)
            ref_out = op(ref_x)
            ref_out.backward(g64)
            for name in dtypes:
                dtype = getattr(torch, name)
                x, g = x64.to(device=device, dtype=dtype), g64.to(device=device, dtype=dtype)
                s = torch.finfo(dtype).bits // 8
                traffic = 2 * (op.nnz * (4 + s) + (len(v) + op.shape[0]) * c * s)
                for kname, fn in kernels(op, device, dtype).items():
                    xx = x.detach().requires_grad_(True)
                    out = fn(xx)
                    out.backward(g)
                    err_out, err_grad = relative_error(out, ref_out.detach()), relative_error(xx.grad, ref_x.grad)
                    secs = fwd_bwd_seconds(fn, x, g, repeats)
                    gbps = traffic / secs / 1e9
                    row = {
                        "V": len(v),
                        "nnz": op.nnz,
                        "C": c,
                        "dtype": name,
                        "kernel": kname,
                        "ms": 1e3 * secs,
                        "err_out": err_out,
                        "err_grad": err_grad,
                        "GBps": gbps,
                        "of_card": gbps / bandwidth if bandwidth else None,
                    }
                    results.append(row)
                    share = f"{row['of_card']:.0%}" if bandwidth else "-"
                    print(
                        f"| {len(v):,} | {op.nnz:,} | {c} | {name} | {kname} | {row['ms']:.3f} | {err_out:.1e} | "
                        f"{err_grad:.1e} | {gbps:.1f} | {share} |",
                        flush=True,
                    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(
                {
                    "device": str(torch.cuda.get_device_name(device)) if device.type == "cuda" else "cpu",
                    "results": results,
                },
                fh,
                indent=1,
            )
    return results


if __name__ == "__main__":
    main()
