"""Time the apply paths of a fixed sparse operator on dense features, forward and backward.

Compares, on a random operator shaped like a mesh operator (rows of ~nnz-per-row random columns
near the diagonal, so that neighbouring rows touch neighbouring features):

- ``coo``: ``torch.sparse.mm`` on the coalesced COO matrix (what ``SparseOperator`` uses off the CPU);
- ``csr-autograd``: ``torch.mm`` on an int32 CSR matrix, backward left to autograd;
- ``csrpair``: :func:`torch_lbo.storage.sparse_apply.csr_matmul`, backward through the stored transpose
  (what ``SparseOperator`` uses on the CPU).

and puts them next to a memory-bandwidth floor measured in the same run: the time to stream the
bytes the product must touch at least once (CSR indices and values, dense input, dense output) at
the bandwidth of a large tensor copy. Prints markdown tables.

Example::

    python benchmarks/bench_apply.py --vertices 100000 --nnz-per-row 100 --channels 1 16 128 --threads 1
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import warnings
from functools import partial

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from torch_lbo.storage.sparse_apply import CSRPair, _transpose_csr, csr_matmul

warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta state")

DTYPES = {"float32": torch.float32, "float64": torch.float64}


def random_operator(n_rows: int, n_cols: int, per_row: int, dtype: torch.dtype, seed: int) -> torch.Tensor:
    """Coalesced COO (n_rows, n_cols): per row, ``per_row`` distinct random columns near the diagonal.

    Columns are a random walk with gaps of 1..9 (mean 5) from a start just left of the diagonal,
    so a row spans about 5 * per_row columns, like a localized kernel on a mesh whose vertices are
    numbered coherently. Columns falling off the matrix are dropped (edge rows have fewer).
    """
    g = torch.Generator().manual_seed(seed)
    gaps = torch.randint(1, 10, (n_rows, per_row), generator=g)
    offsets = gaps.cumsum(1)
    del gaps
    centre = torch.arange(n_rows).mul_(n_cols).div_(n_rows, rounding_mode="floor")
    cols = offsets.add_((centre - 5 * per_row // 2).unsqueeze(1))
    rows = torch.arange(n_rows).unsqueeze(1).expand(-1, per_row)
    keep = (cols >= 0) & (cols < n_cols)
    index = torch.stack([rows[keep], cols[keep]])
    del cols, rows, keep
    values = torch.randn(index.shape[1], generator=g, dtype=torch.float64).to(dtype)
    # rows ascend and each row's columns ascend: the entries are already in coalesced order
    coo = torch.sparse_coo_tensor(index, values, (n_rows, n_cols), is_coalesced=True, check_invariants=False)
    return coo


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up: first-touch page faults, MKL handle set-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def copy_bandwidth(n_bytes: int, repeats: int) -> tuple[float, float]:
    """(GB/s of copy_ into a preallocated tensor, GB/s of clone), counting bytes read + written."""
    src = torch.ones(n_bytes // 4, dtype=torch.float32)
    dst = torch.empty_like(src)
    t_copy = median_time(lambda: dst.copy_(src), repeats)
    t_clone = median_time(lambda: src.clone(), repeats)
    return 2 * n_bytes / t_copy / 1e9, 2 * n_bytes / t_clone / 1e9


def peak_rss_during(fn) -> tuple[float, float | None, object]:
    """(seconds, peak resident memory above the start in GB or None off Linux, result) of ``fn()``."""

    def status(key):
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1]) * 1024 / 1e9
        return None

    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # resets the peak (VmHWM) to the current RSS
        start = status("VmRSS")
    except OSError:
        start = None
    t0 = time.perf_counter()
    out = fn()
    elapsed = time.perf_counter() - t0
    peak = None if start is None else status("VmHWM") - start
    return elapsed, peak, out


def fmt_gb(gb: float | None) -> str:
    return "n/a" if gb is None else f"{gb:.3f}"


def transpose_builders(coo: torch.Tensor):
    a = CSRPair.from_coo(coo).A
    n_rows, n_cols = coo.shape

    def csr32(t):
        return torch.sparse_csr_tensor(
            t.crow_indices().int(), t.col_indices().int(), t.values(), t.shape, check_invariants=False
        )

    def via_coo_t():
        return csr32(coo.t().coalesce().to_sparse_csr())

    def via_to_sparse_csc():
        c = a.to_sparse_csc()
        return torch.sparse_csr_tensor(
            c.ccol_indices(), c.row_indices(), c.values(), (n_cols, n_rows), check_invariants=False
        )

    return {
        "scipy tocsc (used)": lambda: _transpose_csr(a),
        "torch to_sparse_csc": via_to_sparse_csc,
        "coo.t().coalesce().to_sparse_csr()": via_coo_t,
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vertices", type=int, default=100_000, help="V, columns of the operator")
    p.add_argument("--rows", type=int, default=None, help="R, rows of the operator (default: V)")
    p.add_argument("--nnz-per-row", type=int, default=100)
    p.add_argument("--channels", type=int, nargs="+", default=[1, 16, 128], help="K values to time")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--dtype", choices=sorted(DTYPES), default="float32")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per measurement (median reported)")
    p.add_argument("--copy-gb", type=float, default=1.0, help="size of the tensor copied for the bandwidth")
    p.add_argument("--skip-slow", action="store_true", help="skip the COO and CSR-autograd baselines")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    torch.set_num_threads(args.threads)
    dtype = DTYPES[args.dtype]
    n_cols = args.vertices
    n_rows = args.rows or args.vertices
    esize = torch.empty((), dtype=dtype).element_size()

    coo = random_operator(n_rows, n_cols, args.nnz_per_row, dtype, args.seed)
    build_s, build_gb, pair = peak_rss_during(lambda: CSRPair.from_coo(coo))
    nnz = pair.nnz
    isize = pair.A.col_indices().element_size()
    csr = pair.A  # the same int32 CSR matrix, through plain autograd

    bw_copy, bw_clone = copy_bandwidth(int(args.copy_gb * 1e9), args.repeats)

    print(
        f"torch {torch.__version__}, threads {torch.get_num_threads()}, {args.dtype}, "
        f"R={n_rows} V={n_cols} nnz={nnz} ({nnz / n_rows:.1f}/row), index dtype {pair.A.col_indices().dtype}"
    )
    print(f"bandwidth (read+write): copy_ {bw_copy:.1f} GB/s, clone {bw_clone:.1f} GB/s; the floor uses copy_")
    print()
    print("CSRPair.from_coo, and the alternatives for its transpose step:")
    print()
    print("| step | time (s) | peak RSS above start (GB) |")
    print("|---|---|---|")
    print(f"| CSRPair.from_coo (A and AT) | {build_s:.3f} | {fmt_gb(build_gb)} |")
    for name, fn in transpose_builders(coo).items():
        t, gb, out = peak_rss_during(fn)
        del out
        print(f"| AT by {name} | {t:.3f} | {fmt_gb(gb)} |")
    print()

    rows = []
    for k in args.channels:
        g = torch.Generator().manual_seed(args.seed + k)
        x = torch.randn(n_cols, k, generator=g, dtype=dtype).requires_grad_()
        floor_bytes = (n_rows + 1 + nnz) * isize + nnz * esize + (n_cols + n_rows) * k * esize
        floor_fwd = floor_bytes / (bw_copy * 1e9)
        # backward: the same product with AT (grad in is (R, K), grad out is (V, K)): same bytes
        floor_fb = 2 * floor_fwd

        methods = {"csrpair": partial(csr_matmul, pair)}
        if not args.skip_slow:
            methods["csr-autograd"] = partial(torch.mm, csr)
            methods["coo"] = partial(torch.sparse.mm, coo)

        ref = None
        for name, op in methods.items():
            fwd = partial(op, x)
            with torch.no_grad():
                out = fwd()
            if ref is None:
                ref = out
            else:
                err = ((out - ref).abs().max() / ref.abs().max()).item()
                assert err < 1e-4, f"{name} disagrees with csrpair: rel. err {err:.2e}"
            del out

            def fwd_bwd(fwd=fwd, x=x):
                x.grad = None
                fwd().sum().backward()

            t_f = median_time(fwd, args.repeats)
            t_fb = median_time(fwd_bwd, args.repeats)
            rows.append({"k": k, "method": name, "fwd": t_f, "fb": t_fb, "floor_f": floor_fwd, "floor_fb": floor_fb})
            print(f"  K={k:<4d} {name:13s} fwd {t_f * 1e3:9.2f} ms  fwd+bwd {t_fb * 1e3:9.2f} ms", file=sys.stderr)

    print(f"All methods (median of {args.repeats}; bwd = fwd+bwd minus fwd; % of floor = floor time / time):")
    print()
    print("| K | method | fwd (ms) | fwd+bwd (ms) | bwd (ms) | bwd/fwd | fwd % of floor | fwd+bwd % of floor |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        bwd = r["fb"] - r["fwd"]
        print(
            f"| {r['k']} | {r['method']} | {r['fwd'] * 1e3:.2f} | {r['fb'] * 1e3:.2f} | {bwd * 1e3:.2f} | "
            f"{bwd / r['fwd']:.2f} | {100 * r['floor_f'] / r['fwd']:.0f}% | {100 * r['floor_fb'] / r['fb']:.0f}% |"
        )
    print()
    if args.skip_slow:
        return
    print("CSRPair against the baselines (ratios > 1: CSRPair is faster):")
    print()
    print(
        "| K | floor fwd (ms) | ours fwd (ms) | ours fwd+bwd (ms) | COO/ours fwd | COO/ours fwd+bwd | "
        "CSR-autograd/ours fwd+bwd | ours bwd/fwd | ours % of floor (fwd / fwd+bwd) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    by = {(r["k"], r["method"]): r for r in rows}
    for k in args.channels:
        o, c, a = by[k, "csrpair"], by[k, "coo"], by[k, "csr-autograd"]
        print(
            f"| {k} | {o['floor_f'] * 1e3:.2f} | {o['fwd'] * 1e3:.2f} | {o['fb'] * 1e3:.2f} | "
            f"{c['fwd'] / o['fwd']:.1f} | {c['fb'] / o['fb']:.1f} | {a['fb'] / o['fb']:.1f} | "
            f"{(o['fb'] - o['fwd']) / o['fwd']:.2f} | "
            f"{100 * o['floor_f'] / o['fwd']:.0f}% / {100 * o['floor_fb'] / o['fb']:.0f}% |"
        )


if __name__ == "__main__":
    main()
