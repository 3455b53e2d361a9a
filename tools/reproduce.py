"""Reproduce the paper's study in simulation: 5 tasks x 4 methods x 20 trials, then the report.

    python tools/reproduce.py [--tasks insertion door drawer wipe draw] [--vision] [--out runs/study]
                              [--preset study|long|full] [--results-md docs/results_study.md]
                              [--stages collect train eval] [--methods dp cp admitdiff_wo_fc admitdiff]

Low-dimensional observations by default (CPU-sized); ``--vision`` trains on the task's cameras instead.
Resumable: every finished cell (store, training run, evaluation) is skipped on a rerun, so an interrupted
study continues where it stopped. At the end it writes ``docs/results_study.md`` (``_vision`` with
``--vision``) with the commit, the seeds, the preset (configs) and the wall time next to the report's tables:
only numbers this command produced. ``docs/results.md`` quotes and discusses them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import time
from pathlib import Path


def main() -> None:
    from admitdiff import keys
    from admitdiff.evaluation.report import find_runs, report_markdown
    from admitdiff.evaluation.results import seeds_line
    from admitdiff.pipeline import EVALS, PRESETS, STAGES, run_study

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--tasks", nargs="+", default=list(keys.TASKS), choices=list(keys.ALL_TASKS),
                    help="tasks (default: the paper's five; robosuite:wipe, robosuite:door: robosuite's own, reported apart)")
    ap.add_argument("--preset", default="study", choices=sorted(PRESETS),
                    help="study: CPU-sized (the default, what docs/results.md reports); long: the study with 3x the "
                         "teacher and DP steps; full: larger networks")
    ap.add_argument("--vision", action="store_true", help="train on camera images instead of object state")
    ap.add_argument("--out", default=None, help="study folder (default runs/study, with --vision runs/study_vision)")
    ap.add_argument("--results-md", default=None,
                    help="generated results file (default docs/results_study.md, with --vision _vision.md)")
    ap.add_argument("--stages", nargs="+", default=list(STAGES), choices=list(STAGES),
                    help="run only these stages (e.g. collect train now, eval later); finished cells are skipped")
    ap.add_argument("--methods", nargs="+", default=list(EVALS), choices=list(EVALS),
                    help="evaluate only these methods (and train only the runs they need)")
    ap.add_argument("--backend", choices=["local", "ray"], default="local",
                    help="where the evaluation cells run: local ParallelEnv workers or a Ray cluster (docs/distributed.md)")
    ap.add_argument("--address", default=None, help="with --backend ray: a running cluster (auto, HOST:PORT)")
    ap.add_argument("--workers", type=int, default=None, help="collection and evaluation workers (default: the preset's)")
    ap.add_argument("--split", choices=["dev", "test"], default="dev",
                    help="evaluation seeds: dev (tuning, the default) or test (the final tables only: held-out "
                         "world seeds, cells in <out>/results_test)")
    args = ap.parse_args()
    args.out = args.out or ("runs/study_vision" if args.vision else "runs/study")
    args.results_md = args.results_md or f"docs/results_study{'_vision' if args.vision else ''}.md"
    preset = dataclasses.replace(PRESETS[args.preset], low_dim=not args.vision,
                                 workers=args.workers or PRESETS[args.preset].workers)
    t0 = time.perf_counter()
    res = run_study(args.tasks, preset, root=args.out, stages=tuple(args.stages), methods=tuple(args.methods),
                    backend=args.backend, address=args.address, split=args.split)
    wall = time.perf_counter() - t0
    total = sum(res["all_timings"].values())
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    # the plots and the first video of each cell, copied next to the results file, with links that work there
    results_md = Path(args.results_md)
    media = results_md.parent / "media" / preset.name
    report = report_markdown([res["results"]], media, videos_per_cell=1, copy_videos=True,
                             link_prefix=Path(os.path.relpath(media, results_md.parent)).as_posix() + "/")
    md = [
        "# admitdiff: reproduced results (simulation)", "",
        f"Produced by `python tools/reproduce.py --preset {args.preset}{' --vision' if args.vision else ''} "
        f"--split {args.split} "
        f"--tasks {' '.join(args.tasks)} --methods {' '.join(args.methods)}` at commit `{commit}`; the stages took {total / 60:.1f} min in all "
        f"(summed over every run of this study folder, `timings.json`; this invocation: {wall / 60:.1f} min).", "",
        seeds_line(find_runs([res["results"]])[0]), "",
        "Preset:", "", "```json", json.dumps(dataclasses.asdict(preset), indent=2), "```", "",
        "Stage timings (s):", "", "```json", json.dumps(res["all_timings"], indent=2), "```", "",
        f"Report folder (plots, videos): `{Path(res['report']).parent}`", "",
        report,
    ]
    Path(args.results_md).write_text("\n".join(md))
    print(f"wrote {args.results_md}; report at {res['report']}")


if __name__ == "__main__":
    main()
