"""Published results: the per-episode files behind every reported table, committed under ``docs/results/``, and
the tables regenerated from those files only (issue 18 item 5).

A results file (``docs/results*.md``) holds each generated table set between two markers::

    <!-- admitdiff:tables results/demo_drawer level=3 -->
    ... report.tables_markdown of the cells in docs/results/demo_drawer (headings at level 3) ...
    <!-- admitdiff:end -->

(``admitdiff:cells``: ``report.cells_table`` instead, one row per cell folder: an ablation of one export;
``admitdiff:curve``: ``report.curve_table``, success against the teacher's training steps;
``admitdiff:compare``: ``compare.compare_table``, each task and method from cameras beside from object state.)
A block may read several folders, comma-separated (``results/vision_test_drawer,results/study_test_drawer``).

The path is relative to the Markdown file's folder; ``results/<name>/<cell>/`` holds each cell's
``episodes.csv`` and ``meta.json`` (commit, preset, seeds, split, timings), copied there by
:func:`publish` from a study's results folder. :func:`check` regenerates every block and names each one that
differs (``python tools/reproduce.py --check``; ``tests/test_published.py`` runs it on the repository), so no
table cell can be edited by hand or drift from its files.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterable

from admitdiff.fileio import atomic_write_bytes

CELL_FILES = ("episodes.csv", "meta.json")
# report.tables_markdown (a study's tables) | report.cells_table (one row per cell) | report.curve_table (success
# against teacher steps) | compare.compare_table (cameras beside object state, paired)
KINDS = ("tables", "cells", "curve", "compare")
BEGIN = "<!-- admitdiff:{kind} {src} level={level} -->"
END = "<!-- admitdiff:end -->"
_BLOCK = re.compile(r"<!-- admitdiff:(?P<kind>tables|cells|curve|compare) (?P<src>\S+) level=(?P<level>\d) -->\n"
                    r"(?P<body>.*?)"
                    r"<!-- admitdiff:end -->", re.S)


def published_name(results_md: str | Path | None, preset: str, vision: bool, split: str) -> str:
    """The folder name a study's cells and media are published under (docs/results/<name>, docs/media/<name>).

    A results file named ``results_<name>.md`` given by the user gives its own name (``results_long_test_ph.md``
    -> ``long_test_ph``), so two studies of one preset and split never overwrite each other's cells; with no
    file given (``None``), or a file not named that way, the preset's and split's (``study``, ``study_test``,
    ``long_vision``, ...)."""
    stem = Path(results_md).stem if results_md is not None else ""
    if stem.startswith("results_") and len(stem) > len("results_"):
        return stem[len("results_"):]
    return f"{preset}{'_vision' if vision else ''}{'_test' if split == 'test' else ''}"


def publish(results_root: str | Path, dest: str | Path, names: Iterable[str] | None = None) -> list[Path]:
    """Copy every cell of ``results_root`` (a folder of ``admitdiff eval`` results folders; only those named in
    ``names`` if given) to ``dest/<cell>/``: its ``episodes.csv`` and ``meta.json`` only (the traces and videos
    stay in the run). Each file is written atomically; a cell already in ``dest`` is replaced, others are
    kept. Returns the cell folders written."""
    src, out = Path(results_root), Path(dest)
    keep = None if names is None else set(names)
    return [publish_cell(cell, out / cell.name)
            for cell in sorted(p for p in src.iterdir() if p.is_dir() and (p / "episodes.csv").is_file())
            if keep is None or cell.name in keep]


def publish_cell(cell: str | Path, dest: str | Path) -> Path:
    """Copy one cell's ``episodes.csv`` and ``meta.json`` to ``dest`` (atomically); returns ``dest``."""
    cell, dest = Path(cell), Path(dest)
    for name in CELL_FILES:
        if (cell / name).is_file():
            atomic_write_bytes(dest / name, (cell / name).read_bytes())
    return dest


def shift_headings(text: str, level: int) -> str:
    """Move the level-2 headings report.py writes to ``level``."""
    return re.sub(r"(?m)^## ", "#" * level + " ", text)


def generate(md_dir: str | Path, src: str, level: int = 3, kind: str = "tables") -> str:
    """The block's body: :func:`report.tables_markdown` (``kind="tables"``), :func:`report.cells_table`
    (``"cells"``), :func:`report.curve_table` (``"curve"``) or :func:`compare.compare_table` (``"compare"``) of
    the cells in ``md_dir/src`` (``src``: one folder or several, comma-separated), headings at ``level``, paths
    written as in ``src`` (so the text does not depend on where the repository lies)."""
    from admitdiff.evaluation.compare import compare_table
    from admitdiff.evaluation.report import cells_table, curve_table, find_runs, tables_markdown

    if kind not in KINDS:
        raise ValueError(f"unknown block kind {kind!r}; choices are {list(KINDS)}")
    parts = src.split(",")
    roots = [Path(md_dir) / part for part in parts]
    runs, problems = find_runs(roots)
    make = {"tables": tables_markdown, "cells": cells_table, "curve": curve_table, "compare": compare_table}[kind]
    text = make(runs, problems)
    for root, part in zip(roots, parts):
        text = text.replace(str(root), part)
    return shift_headings(text, level).rstrip("\n") + "\n"


def block(md_dir: str | Path, src: str, level: int = 3, kind: str = "tables") -> str:
    """A whole generated block, markers included."""
    return BEGIN.format(kind=kind, src=src, level=level) + "\n" + generate(md_dir, src, level, kind) + END


def check(md_path: str | Path) -> list[str]:
    """Regenerate every block of ``md_path``; one line per block that differs (its source and first differing
    line), or whose source folder is missing. Empty: all agree."""
    md_path = Path(md_path)
    text = md_path.read_text()
    bad = []
    for m in _BLOCK.finditer(text):
        src, level = m["src"], int(m["level"])
        missing = [part for part in src.split(",") if not (md_path.parent / part).is_dir()]
        if missing:
            bad.append(f"{md_path}: block from {src}: the folder {md_path.parent / missing[0]} is missing")
            continue
        want = generate(md_path.parent, src, level, m["kind"])
        if m["body"] != want:
            got_l, want_l = m["body"].splitlines(), want.splitlines()
            i = next((i for i, (a, b) in enumerate(zip(got_l, want_l)) if a != b), min(len(got_l), len(want_l)))
            bad.append(f"{md_path}: block from {src} differs from its files at its line {i + 1}: "
                       f"{(got_l[i] if i < len(got_l) else '<end>')!r} should be "
                       f"{(want_l[i] if i < len(want_l) else '<end>')!r}")
    return bad


def blocks(md_path: str | Path) -> list[str]:
    """The source folders of the generated blocks in ``md_path`` (in order)."""
    return [m["src"] for m in _BLOCK.finditer(Path(md_path).read_text())]


def regenerate(md_path: str | Path) -> int:
    """Rewrite every block of ``md_path`` from its files (after a deliberate change of the table code);
    returns the number of blocks."""
    md_path = Path(md_path)
    text = md_path.read_text()
    n = len(list(_BLOCK.finditer(text)))
    new = _BLOCK.sub(lambda m: block(md_path.parent, m["src"], int(m["level"]), m["kind"]), text)
    atomic_write_bytes(md_path, new.encode())
    return n

