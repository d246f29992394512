"""Cell-by-cell: the corrected operator against min(eq. (14), cotan), from paper-tables output.

    torch-lbo paper-tables --table 1 --out docs/reproduction
    torch-lbo paper-tables --table 1 --methods corrected --out docs/beyond
    python benchmarks/beyond_compare.py docs/reproduction/table1.md docs/beyond/table1.md [--plot PNG]

Reads the markdown tables written by ``torch-lbo paper-tables`` (any number of files; later
files add methods), and prints for every (surface, mesh) the corrected error, the best of
'ours' (eq. (14)) and 'cotan', the ratio, and whether the corrected operator wins.
"""

from __future__ import annotations

import re
import sys


def read_tables(paths: list[str]) -> dict[tuple[str, str], list[float]]:
    cells: dict[tuple[str, str], list[float]] = {}
    for path in paths:
        with open(path) as fh:
            for line in fh:
                m = re.match(r"\| (F\d) \| (\w+) \| (.*) \|$", line.strip())
                if m:
                    values = [float(c.split("/")[0]) for c in m.group(3).split(" | ")]
                    cells[(m.group(1), m.group(2))] = values
    return cells


def plot(cells: dict[tuple[str, str], list[float]], path: str) -> None:
    """One log-log panel per surface: eq. (14), cotan and corrected against the mesh level."""
    from torch_lbo.plotting import pyplot

    plt = pyplot()
    if plt is None:
        return
    surfaces = sorted({s for s, m in cells if m == "corrected"})
    fig, axes = plt.subplots(1, len(surfaces), figsize=(3.2 * len(surfaces), 3.0), squeeze=False)
    for ax, s in zip(axes[0], surfaces, strict=False):
        for m, style in (("ours", "o-"), ("cotan", "s--"), ("corrected", "^-")):
            y = cells[(s, m)]
            x = [2.0**-k for k in range(len(y))]
            ax.loglog(x, y, style, label={"ours": "eq. (14)"}.get(m, m))
        ax.set_title(s, fontsize=9)
        ax.set_xlabel("relative mesh size", fontsize=8)
    axes[0][0].set_ylabel("max | |Lx|/2 - |H| |", fontsize=8)
    axes[0][0].legend(fontsize=7)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    print(f"picture: {path}")


def main() -> None:
    args = sys.argv[1:]
    png = None
    if "--plot" in args:
        i = args.index("--plot")
        png = args[i + 1]
        args = args[:i] + args[i + 2 :]
    cells = read_tables(args)
    surfaces = sorted({s for s, _ in cells})
    print("| surface | mesh | corrected | eq. (14) | cotan | corrected / min | wins |")
    print("|---|---|---|---|---|---|---|")
    wins = total = 0
    for s in surfaces:
        if (s, "corrected") not in cells:
            continue
        for k, c in enumerate(cells[(s, "corrected")]):
            if k >= min(len(cells[(s, "ours")]), len(cells[(s, "cotan")])):
                print(f"| {s} | {k + 1} | {c:.3g} | - | - | - | (not measured) |")
                continue
            ours, cot = cells[(s, "ours")][k], cells[(s, "cotan")][k]
            best = min(ours, cot)
            win = c < best
            wins += win
            total += 1
            print(
                f"| {s} | {k + 1} | {c:.3g} | {ours:.3g} | {cot:.3g} | {c / best:.3f} | {'yes' if win else '**no**'} |"
            )
    print(f"\ncorrected wins {wins} of {total} cells")
    if png:
        plot(cells, png)


if __name__ == "__main__":
    main()
