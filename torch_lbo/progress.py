"""One progress helper for every long loop of the library (tqdm).

``progress`` means the same everywhere it is accepted: ``True`` always shows a bar, ``False``
never does, ``None`` (the default) shows one only for long work: at least ``auto_min`` items,
which each caller sets for its unit (:data:`AUTO_MIN_ROWS` rows of an operator, below which a
build finishes in a second or two; a single mesh or table job is already long).
"""

from __future__ import annotations

from tqdm.auto import tqdm

__all__ = ["AUTO_MIN_ROWS", "progress_bar"]

#: Rows of a build from which ``progress=None`` shows a bar.
AUTO_MIN_ROWS = 2000


def progress_bar(
    total: int, desc: str, progress: bool | None, unit: str = "vertex", auto_min: int = AUTO_MIN_ROWS
) -> tqdm:
    """A tqdm bar over ``total`` items, shown as ``progress`` says (see the module docstring)."""
    if progress is not None and not isinstance(progress, bool):
        raise TypeError(f"`progress` must be True, False or None, got {progress!r}")
    disable = (total < auto_min) if progress is None else not progress
    return tqdm(total=total, desc=desc, unit=unit, disable=disable, leave=False)
