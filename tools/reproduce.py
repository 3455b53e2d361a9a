"""Reproduce the paper's study in simulation: 5 tasks x 4 methods x 20 trials, then the report.

    python tools/reproduce.py [--tasks insertion door drawer wipe draw] [--vision] [--out runs/study]
                              [--preset study|long|full] [--results-md docs/results_study.md]
                              [--stages collect train eval curve] [--methods dp cp admitdiff_wo_fc admitdiff]
                              [--split dev|test] [--backend local|ray] [--train-seed N]
    python tools/reproduce.py --check         # every committed table against its per-episode files

Low-dimensional observations by default (CPU-sized); ``--vision`` trains on the task's cameras instead.
Resumable: every finished cell (store, training run, evaluation) is skipped on a rerun, so an interrupted
study continues where it stopped. At the end it writes ``docs/results_study.md`` (``_vision`` with
``--vision``) with the commit, the seeds, the preset (configs) and the wall time next to the report's tables,
and commits each cell's ``episodes.csv`` and ``meta.json`` to ``docs/results/<preset>[_vision][_test]/``: the
tables are a generated block of those files (``evaluation.published``), which ``--check`` recomputes (exit 1 on
any difference). Only numbers this command produced. ``docs/results.md`` quotes and discusses them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def main() -> None:
    from admitdiff.evaluation.published import published_name
    from admitdiff.pipeline import PRESETS, run_study

    ap = _parser()
    args = ap.parse_args()
    if args.check or args.regenerate:
        sys.exit(check_or_regenerate(args.regenerate))
    args.out = args.out or ("runs/study_vision" if args.vision else "runs/study")
    name = published_name(args.results_md, args.preset, args.vision, args.split)
    args.results_md = args.results_md or f"docs/results_study{'_vision' if args.vision else ''}.md"
    if args.train_seed < 0:
        ap.error(f"--train-seed must be >= 0, got {args.train_seed}")
    if args.lanes is not None and args.lanes < 1:
        ap.error(f"--lanes must be >= 1, got {args.lanes}")
    preset = dataclasses.replace(PRESETS[args.preset], low_dim=not args.vision, train_seed=args.train_seed)
    if args.workers:
        preset = preset.with_workers(args.workers)
    if args.lanes:
        preset = dataclasses.replace(preset, lanes=args.lanes)
    t0 = time.perf_counter()
    res = run_study(args.tasks, preset, root=args.out, stages=tuple(args.stages), methods=tuple(args.methods),
                    backend=args.backend, address=args.address, split=args.split)
    _write_results(args, name, preset, res, time.perf_counter() - t0)
    print(f"wrote {args.results_md}; report at {res['report']}")


def _parser() -> argparse.ArgumentParser:
    """The command line (``--check`` / ``--regenerate`` run nothing else)."""
    from admitdiff import keys
    from admitdiff.pipeline import EVALS, PRESETS, STAGES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--tasks", nargs="+", default=list(keys.TASKS), choices=list(keys.ALL_TASKS),
                    help="tasks (default: the paper's five; robosuite:wipe, robosuite:door: robosuite's own, reported apart)")
    ap.add_argument("--preset", default="study", choices=sorted(PRESETS),
                    help="study: CPU-sized (the default, what docs/results.md reports); long: the study with 3x the "
                         "teacher and DP steps; full: larger networks")
    ap.add_argument("--vision", action="store_true", help="train on camera images instead of object state")
    ap.add_argument("--out", default=None, help="study folder (default runs/study, with --vision runs/study_vision)")
    ap.add_argument("--results-md", default=None,
                    help="generated results file (default docs/results_study.md, with --vision _vision.md); "
                         "a docs/results_<name>.md publishes its cells and media as docs/results/<name>, "
                         "docs/media/<name>")
    ap.add_argument("--stages", nargs="+", default=list(STAGES), choices=list(STAGES),
                    help="run only these stages (e.g. collect train now, eval later; curve: the budget curve of a "
                         "preset that keeps teacher checkpoints, `long`); finished cells are skipped")
    ap.add_argument("--methods", nargs="+", default=list(EVALS), choices=list(EVALS),
                    help="evaluate only these methods (and train only the runs they need)")
    ap.add_argument("--backend", choices=["local", "ray"], default="local",
                    help="where the evaluation cells run: local ParallelEnv workers or a Ray cluster (docs/distributed.md)")
    ap.add_argument("--address", default=None, help="with --backend ray: a running cluster (auto, HOST:PORT)")
    ap.add_argument("--workers", type=int, default=None, help="collection and evaluation workers, every cell "
                    "(default: the preset's; study and long evaluate DP on 8)")
    ap.add_argument("--lanes", type=int, default=None, metavar="N",
                    help="stages side by side, each in its own process on its share of the cores (default: the "
                         "preset's; study and long 1, as every published cell was made)")
    ap.add_argument("--train-seed", type=int, default=0, metavar="N",
                    help="seed_everything of every training (default 0, what the published trainings used); another "
                         "N trains the same preset independently (use its own --out)")
    ap.add_argument("--split", choices=["dev", "test"], default="dev",
                    help="evaluation seeds: dev (tuning, the default) or test (the final tables only: held-out "
                         "world seeds, cells in <out>/results_test)")
    ap.add_argument("--check", action="store_true",
                    help="regenerate every table block of docs/results*.md from the committed per-episode files "
                         "(docs/results/) and exit 1 on any difference; runs nothing else")
    ap.add_argument("--regenerate", action="store_true",
                    help="rewrite those table blocks from their files (after a deliberate change of the table code)")
    return ap


def _write_results(args, name: str, preset, res: dict, wall: float) -> None:
    """The results file ``args.results_md``: provenance, preset, timings, the tables as generated blocks of the
    cells published under docs/results/<name>, the report's plots and videos, the budget curve if any."""
    from admitdiff.evaluation.published import block, publish, shift_headings
    from admitdiff.evaluation.report import report_markdown
    from admitdiff.fileio import atomic_write_bytes

    from admitdiff import keys
    from admitdiff.pipeline import EVALS

    # only this invocation's tasks: a study folder may hold other tasks' cells (published under their own name)
    timings = {k: v for k, v in res["all_timings"].items() if k.split("/")[0] in args.tasks}
    cells = [f"{keys.task_slug(t)}_{m}" for t in args.tasks for m in EVALS]
    cell_dirs = [Path(res["results"]) / c for c in cells if (Path(res["results"]) / c / "episodes.csv").is_file()]
    total = sum(timings.values())
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    # the plots and the first video of each cell, copied next to the results file, with links that work there
    results_md = Path(args.results_md)
    media = results_md.parent / "media" / name   # plots and videos; the split's own (a test run keeps the dev media)
    report = report_markdown(cell_dirs, media, videos_per_cell=1, copy_videos=True, tables=False,
                             link_prefix=Path(os.path.relpath(media, results_md.parent)).as_posix() + "/")
    # every cell's episodes.csv + meta.json committed under docs/results/<name>, the tables generated from them
    published = results_md.parent / "results" / name
    publish(res["results"], published, names=cells)
    src = Path(os.path.relpath(published, results_md.parent)).as_posix()
    md = [
        "# admitdiff: reproduced results (simulation)", "",
        f"Produced by `python tools/reproduce.py --preset {args.preset}{' --vision' if args.vision else ''} "
        f"--split {args.split}{f' --lanes {args.lanes}' if args.lanes else ''} "
        f"--tasks {' '.join(args.tasks)} --methods {' '.join(args.methods)}` at commit `{commit}`; the stages' walls "
        f"sum to {total / 60:.1f} min (this study folder's stages of these tasks, summed over every run of it, "
        f"`timings.json`; with lanes > 1 stages overlap, so the sum exceeds the elapsed time; this invocation: "
        f"{wall / 60:.1f} min).", "",
        "Each cell ran at the commit and on the workers its `meta.json` records (a cell finished by an earlier "
        "run of this folder, or linked in from another study, is not rerun):", "", *_cell_provenance(published),
        "", "Preset:", "", "```json", json.dumps(dataclasses.asdict(preset), indent=2), "```", "",
        "Stage timings (s):", "", "```json", json.dumps(timings, indent=2), "```", "",
        f"Report folder (plots, videos): `{Path(res['report']).parent}`", "",
        f"## Tables (generated from the committed per-episode files in `{src}/`; "
        "`python tools/reproduce.py --check` recomputes them)", "",
        block(results_md.parent, src, level=3), "",
        "## Plots and videos (from the run's traces; the traces are not committed)", "",
        shift_headings(report, 3),
    ]
    if res["curve"]:   # the budget curve: success against teacher steps (AdmitDiff and CP)
        from admitdiff.evaluation.report import find_runs, plot_budget_curve

        publish(res["curve"], f"{published}_curve")
        plot = plot_budget_curve(find_runs([res["curve"]])[0], media)
        md += ["## Success against teacher steps (the budget curve; a student distilled from each kept teacher "
               "checkpoint)", "", block(results_md.parent, f"{src}_curve", level=3, kind="curve"), ""]
        if plot:
            md += [f"![Success against teacher steps]({Path(os.path.relpath(plot, results_md.parent)).as_posix()})", ""]
    atomic_write_bytes(results_md, "\n".join(md).encode())


def _cell_provenance(published: Path) -> list[str]:
    """One markdown line per published cell: its commit and evaluation workers, read from its meta.json."""
    lines = []
    for meta_path in sorted(Path(published).glob("*/meta.json")):
        meta = json.loads(meta_path.read_text())
        lines.append(f"- `{meta_path.parent.name}`: commit `{str(meta.get('commit', '?'))[:7]}`, "
                     f"{meta.get('workers', '?')} workers, {meta.get('split', '?')} split")
    return lines


def check_or_regenerate(regenerate: bool) -> int:
    """``--check`` / ``--regenerate`` over every docs/*.md holding a generated block; the exit status."""
    from admitdiff.evaluation import published

    docs = Path(__file__).resolve().parents[1] / "docs"
    files = [p for p in sorted(docs.glob("*.md")) if published.blocks(p)]
    if regenerate:
        for p in files:
            print(f"{p}: {published.regenerate(p)} block(s) regenerated")
        return 0
    bad = [line for p in files for line in published.check(p)]
    for line in bad:
        print(line, file=sys.stderr)
    n = sum(len(published.blocks(p)) for p in files)
    print(f"checked {n} generated block(s) in {len(files)} file(s): "
          + ("all agree with their per-episode files" if not bad else f"{len(bad)} differ"))
    return 1 if bad else 0


if __name__ == "__main__":
    main()
