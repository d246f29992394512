"""Every ```python block of README.md and docs/**/*.md runs.

A page's blocks run in order in one namespace (a block may use what an earlier block of the same
page defined, so a page may open with a setup block it shows). Each page runs in a fresh temporary
folder that links the repository's folders (``tests/data/bunny_small.ply`` reads as in a checkout;
files a page writes land in the temporary folder), with ``HOME`` and ``TORCH_LBO_CACHE`` there too,
so that ``"~/..."`` paths never touch the real home. A block is skipped only when it carries the
line ``# doc-test: skip (<reason>)`` and the reason is one of :data:`SKIP_REASONS` (a CUDA device,
a file the repository does not ship); each skip is reported as a :class:`DocBlockSkipped` warning
and counted by :func:`test_skipped_blocks_are_few_and_named`. A page of an optional extra
(:data:`EXTRAS`) is skipped as a whole, with the reason, where that extra is not installed (CI
installs every extra, so it runs there).
"""

from __future__ import annotations

import ast
import re
import traceback
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
SKIP_MARK = re.compile(r"^\s*# doc-test: skip \((?P<reason>[^)]+)\)", re.MULTILINE)
#: The only reasons a block may be skipped for (what a CPU-only checkout cannot provide).
SKIP_REASONS = ("needs CUDA", "needs a file not in the repository")
#: Pages that need an optional extra: page name -> (module, extra).
EXTRAS = {"pyg.md": ("torch_geometric", "pyg"), "datasets.md": ("distributed", "dask")}
_FENCE = re.compile(r"^```python[ \t]*\n(?P<code>.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)


class DocBlockSkipped(UserWarning):
    """A documentation block that the doc test did not run (and why)."""


def python_blocks(text: str) -> list[tuple[int, str]]:
    """The ```python blocks of a Markdown text: (line of the block's first code line, code)."""
    return [(text.count("\n", 0, m.start("code")) + 1, m.group("code")) for m in _FENCE.finditer(text)]


def run_blocks(name: str, blocks: list[tuple[int, str]]) -> list[str]:
    """Execute ``blocks`` of the page ``name`` in order in one namespace; returns the skipped blocks.

    Raises
    ------
    AssertionError
        The first block that raises, with the page, the line in the page and the error.
    """
    namespace: dict = {"__name__": "doc_page"}
    skipped = []
    for k, (line, code) in enumerate(blocks, start=1):
        mark = SKIP_MARK.search(code)
        if mark:
            skipped.append(f"{name} block {k} (line {line}): {mark.group('reason')}")
            continue
        tree = ast.parse(code, filename=name)
        ast.increment_lineno(tree, line - 1)
        try:
            exec(compile(tree, name, "exec"), namespace)
        except Exception as exc:
            frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == name]
            where = frames[-1].lineno if frames else line
            raise AssertionError(
                f"{name} block {k} (line {line}) fails at line {where}: {type(exc).__name__}: {exc}"
            ) from exc
    return skipped


@pytest.fixture
def page_folder(tmp_path, monkeypatch):
    """A temporary working folder that reads like the repository's root."""
    for entry in ("tests", "examples", "benchmarks", "docs"):
        (tmp_path / entry).symlink_to(ROOT / entry, target_is_directory=True)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("TORCH_LBO_CACHE", str(home / "cache"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks(p.read_text())], ids=lambda p: p.name)
def test_page_runs(page, page_folder):
    if page.name in EXTRAS:
        module, extra = EXTRAS[page.name]
        pytest.importorskip(module, reason=f"{page.name} needs the {extra} extra: pip install 'torch-lbo[{extra}]'")
    skipped = run_blocks(page.relative_to(ROOT).as_posix(), python_blocks(page.read_text()))
    for text in skipped:
        warnings.warn(DocBlockSkipped(text), stacklevel=1)
    assert not (page_folder / "~").exists(), f"{page.name} made a folder literally named '~'"


def test_skipped_blocks_are_few_and_named():
    skipped = [
        (page.name, mark.group("reason"))
        for page in PAGES
        for _, code in python_blocks(page.read_text())
        for mark in [SKIP_MARK.search(code)]
        if mark
    ]
    bad = [s for s in skipped if s[1] not in SKIP_REASONS]
    assert not bad, f"blocks skipped for a reason other than {SKIP_REASONS}: {bad}"
    assert len(skipped) <= 3, f"{len(skipped)} documentation blocks skipped: {skipped}"


def test_a_broken_block_fails_with_its_page_and_line(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# t\n\n```python\nx = 1\n```\n\ntext\n\n```python\ny = x + 1\nz = y / 0\n```\n")
    blocks = python_blocks(page.read_text())
    assert [line for line, _ in blocks] == [4, 10]
    with pytest.raises(AssertionError, match=r"block 2 \(line 10\) fails at line 11: ZeroDivisionError"):
        run_blocks("page.md", blocks)


def test_a_marked_block_is_skipped_and_reported():
    blocks = [(3, "x = 1\n"), (7, "# doc-test: skip (needs CUDA)\nx.cuda()\n"), (12, "assert x == 1\n")]
    assert run_blocks("page.md", blocks) == ["page.md block 2 (line 7): needs CUDA"]
