"""One progress helper for every long loop of the library (tqdm).

``progress`` means the same everywhere it is accepted: ``True`` always shows a bar, ``False``
never does, ``None`` (the default) shows one only for work that lasts: at least ``auto_min``
items, which each caller sets for its unit (:data:`AUTO_MIN_ROWS` rows of an operator; a single
mesh or table job), and then only once the work has run for :data:`AUTO_DELAY` seconds, so that
a build that ends sooner (a 2,562-vertex local fit takes ~0.1 s) never flashes a bar.
"""

from __future__ import annotations

from tqdm.auto import tqdm

__all__ = ["AUTO_DELAY", "AUTO_MIN_ROWS", "progress_bar"]

#: Rows of a build from which ``progress=None`` may show a bar.
AUTO_MIN_ROWS = 2000
#: Seconds of work after which ``progress=None`` shows the bar (tqdm's ``delay``).
AUTO_DELAY = 1.0


def progress_bar(
    total: int, desc: str, progress: bool | None, unit: str = "vertex", auto_min: int = AUTO_MIN_ROWS
) -> tqdm:
    """A tqdm bar over ``total`` items, shown as ``progress`` says (see the module docstring)."""
    if progress is not None and not isinstance(progress, bool):
        raise TypeError(f"`progress` must be True, False or None, got {progress!r}")
    disable = (total < auto_min) if progress is None else not progress
    delay = AUTO_DELAY if progress is None else 0.0
    return tqdm(total=total, desc=desc, unit=unit, disable=disable, leave=False, delay=delay)
