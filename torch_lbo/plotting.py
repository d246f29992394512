"""matplotlib as an optional extra: one place that imports it headless or says how to get it."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

__all__ = ["picture_path", "pyplot"]


def picture_path(out: str | None, name: str) -> Path | None:
    """Where a picture goes: ``out`` when given, ``name`` in the temp folder when None, nowhere for ''."""
    if out is None:
        return Path(tempfile.gettempdir()) / name
    return Path(out) if out else None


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
