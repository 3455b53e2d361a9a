"""Reproduce the paper's study in simulation: 5 tasks x 4 methods x 20 trials, then the report.

    python tools/reproduce.py [--tasks insertion door drawer wipe draw] [--vision] [--out runs/study]
                              [--preset study|full] [--results-md docs/results.md]

Low-dimensional observations by default (CPU-sized); ``--vision`` trains on the task's cameras instead.
Resumable: every finished cell (store, training run, evaluation) is skipped on a rerun, so an interrupted
study continues where it stopped. At the end it writes ``docs/results.md`` with the commit, the seeds, the
preset (configs) and the wall time next to the report's tables: only numbers this command produced.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path


def main() -> None:
    from admitdiff import keys
    from admitdiff.pipeline import PRESETS, STAGES, run_study

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--tasks", nargs="+", default=list(keys.TASKS), choices=list(keys.TASKS))
    ap.add_argument("--preset", default="study", choices=sorted(PRESETS),
                    help="study: CPU-sized (the default, what docs/results.md reports); full: larger networks")
    ap.add_argument("--vision", action="store_true", help="train on camera images instead of object state")
    ap.add_argument("--out", default="runs/study")
    ap.add_argument("--results-md", default="docs/results.md")
    ap.add_argument("--stages", nargs="+", default=list(STAGES), choices=list(STAGES),
                    help="run only these stages (e.g. collect train now, eval later); finished cells are skipped")
    args = ap.parse_args()
    preset = dataclasses.replace(PRESETS[args.preset], low_dim=not args.vision)
    t0 = time.perf_counter()
    res = run_study(args.tasks, preset, root=args.out, stages=tuple(args.stages))
    wall = time.perf_counter() - t0
    total = sum(res["all_timings"].values())
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    report = _with_media(Path(res["report"]), Path(args.results_md), preset.name)
    md = [
        "# admitdiff: reproduced results (simulation)", "",
        f"Produced by `python tools/reproduce.py --preset {args.preset}{' --vision' if args.vision else ''} "
        f"--tasks {' '.join(args.tasks)}` at commit `{commit}`; the stages took {total / 60:.1f} min in all "
        f"(summed over every run of this study folder, `timings.json`; this invocation: {wall / 60:.1f} min).", "",
        "Seeds: demonstrations use world seeds 0..episodes-1 per task; evaluation worlds are drawn from seed 0 "
        "(every world seed >= 1,000,000, see each run's meta.json).", "",
        "Preset:", "", "```json", json.dumps(dataclasses.asdict(preset), indent=2), "```", "",
        "Stage timings (s):", "", "```json", json.dumps(res["all_timings"], indent=2), "```", "",
        f"Report folder (plots, videos): `{Path(res['report']).parent}`", "",
        report,
    ]
    Path(args.results_md).write_text("\n".join(md))
    print(f"wrote {args.results_md}; report at {res['report']}")


def _with_media(report_md: Path, results_md: Path, name: str) -> str:
    """The report's text with its plots, and the first video of each (task, method) cell, copied next to
    ``results_md`` (``media/<name>/``) and the links rewritten to them; other videos are left out."""
    media = results_md.parent / "media" / name
    (media / "videos").mkdir(parents=True, exist_ok=True)
    rel = lambda p: os.path.relpath(p, results_md.parent)  # noqa: E731
    seen: set[str] = set()
    lines = []
    for line in report_md.read_text().splitlines():
        img = re.fullmatch(r"!\[(.*)\]\(([^)/]+\.png)\)", line)
        vid = re.fullmatch(r"- (\w+) / (\w+): \[(.+\.mp4)\]\((.+)\)", line)
        if img:
            shutil.copy2(report_md.parent / img.group(2), media / img.group(2))
            line = f"![{img.group(1)}]({rel(media / img.group(2))})"
        elif vid:
            task, method, fname, link = vid.groups()
            if f"{task}/{method}" in seen:
                continue
            seen.add(f"{task}/{method}")
            dst = media / "videos" / f"{task}_{method}_{fname}"
            shutil.copy2((report_md.parent / link).resolve(), dst)
            line = f"- {task} / {method}: [{fname}]({rel(dst)})"
        lines.append(line)
    return "\n".join(lines)


if __name__ == "__main__":
    main()
