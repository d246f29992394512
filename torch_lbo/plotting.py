"""matplotlib as an optional extra: one place that imports it headless or says how to get it."""

from __future__ import annotations

from typing import Any

__all__ = ["pyplot"]


def pyplot() -> Any | None:
    """``matplotlib.pyplot`` on the Agg backend, or None (with a hint printed) when not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no picture (pip install 'torch-lbo[plot]')")
        return None
    return plt
