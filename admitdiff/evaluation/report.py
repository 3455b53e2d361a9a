"""``admitdiff report``: a Markdown report over evaluation results folders, in the shape of the paper's results.

- success-rate table per task and method (the paper's Table II) with Wilson 95 % intervals;
- contact-force box plot per task and method (the paper's Fig. of contact force mean/std);
- force tracking per task and method: RMSE over all contact and over the steady pull, chatter (power
  above 5 Hz), force-limit hits, chunk hand-over steps of p_d and F_d (``evaluation.metrics``);
- force tracking on ``drawer``: desired chunk points (10 Hz), interpolated desired (500 Hz), measured;
- door-opening contact force mean and std over normalized episode time;
- rollout video links;
- the project's targets checked against the numbers, and what is missing from the folders.

Plots are matplotlib PNGs (Agg backend). A missing or partial results file is reported, not fatal.
"""

from __future__ import annotations

import math
import os
import shutil
import statistics
from pathlib import Path

import numpy as np

from admitdiff import keys
from admitdiff.evaluation.metrics import CONTACT_THRESHOLD_N
from admitdiff.evaluation.results import (METHOD_LABELS, METHODS, RunResults, atomic_write_bytes, seed_problems,
                                         seeds_line)

TASK_LABELS = {"insertion": "Insertion", "door": "DoorOpening", "drawer": "Dragging", "wipe": "Wiping",
               "draw": "Drawing", "robosuite:door": "robosuite Door", "robosuite:wipe": "robosuite Wipe"}
# how far a task got at the episode's end (``rollout.task_progress``): its unit label and number format
PROGRESS_UNITS = {"insertion": ("m deep", ".3f"), "door": ("rad open", ".2f"), "drawer": ("m open", ".3f"),
                  "wipe": ("erased", ".2f"), "draw": ("inked", ".2f"),
                  "robosuite:door": ("final hinge angle (rad)", ".2f"),
                  "robosuite:wipe": ("markers wiped (fraction)", ".2f")}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> Path:
    """Lay out, write (110 dpi) and close a report figure; returns its path."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt_rate(s: dict) -> str:
    if not s["trials"]:
        return "–"
    lo, hi = s["wilson95"]
    return f"{100 * s['success_rate']:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}] (n={s['trials']})"


def _runs_by_cell(runs: list[RunResults]) -> dict[tuple[str, str], list[RunResults]]:
    """Every run of each (task, method), in the order given."""
    by_cell: dict[tuple[str, str], list[RunResults]] = {}
    for r in runs:
        if r.task and r.method:
            by_cell.setdefault((r.task, r.method), []).append(r)
    return by_cell


def cells_of(runs: list[RunResults]) -> dict[tuple[str, str], RunResults]:
    """The runs by (task, method); a later run of the same cell replaces an earlier one
    (:func:`duplicate_problems` says so in the report)."""
    return {cell: rs[-1] for cell, rs in _runs_by_cell(runs).items()}


def duplicate_problems(runs: list[RunResults]) -> list[str]:
    """One line per (task, method) given by more than one run (e.g. a study's results folder and its budget
    curve's, passed together): the tables show the last one, which the line names."""
    return [f"{t}/{m}: {len(rs)} runs ({', '.join(f'`{r.root}`' for r in rs)}); the tables use the last, "
            f"`{rs[-1].root}`" for (t, m), rs in _runs_by_cell(runs).items() if len(rs) > 1]


def success_table(cells) -> str:
    tasks = [t for t in keys.TASKS if any(t == c[0] for c in cells)]
    methods = [m for m in METHODS if any(m == c[1] for c in cells)]
    head = "| Method | " + " | ".join(TASK_LABELS[t] for t in tasks) + " | Average |"
    lines = [head, "|" + "---|" * (len(tasks) + 2)]
    for m in methods:
        rates, row = [], []
        for t in tasks:
            r = cells.get((t, m))
            if r is None:
                row.append("–")
                continue
            s = r.summary()
            row.append(_fmt_rate(s))
            if s["trials"]:
                rates.append(s["success_rate"])
        avg = f"{100 * np.mean(rates):.0f}%" if rates else "–"
        lines.append(f"| {METHOD_LABELS[m]} | " + " | ".join(row) + f" | {avg} |")
    return "\n".join(lines)


def force_table(cells) -> str:
    tasks = [t for t in keys.TASKS if any(t == c[0] for c in cells)]
    methods = [m for m in METHODS if any(m == c[1] for c in cells)]
    lines = ["| Method | " + " | ".join(TASK_LABELS[t] for t in tasks) + " |", "|" + "---|" * (len(tasks) + 1)]
    for m in methods:
        row = []
        for t in tasks:
            r = cells.get((t, m))
            s = r.summary() if r else None
            row.append("–" if not s or not math.isfinite(s["force_mean_n"]) else
                       f"{s['force_mean_n']:.1f} ± {_num(s['force_mean_std_n'], '.1f')} "
                       f"(peak {_num(s['force_peak_median_n'], '.1f')})")
        lines.append(f"| {METHOD_LABELS[m]} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def outside_table(cells) -> str:
    """robosuite's tasks (outside benchmarks, not in the paper's averages): success by robosuite's own
    ``_check_success``, how far the task got (``task_progress``), contact force and tracking, per method."""
    lines = ["| Task | Method | Success (robosuite's criterion) | Progress at the end | Contact force mean ± std "
             "across episodes (N) | Peak, median (N) | RMSE contact (N) | Force limit: episodes triggered, substeps "
             "per episode |", "|---|---|---|---|---|---|---|---|"]
    for t, m, s in _summaries(cells, keys.ROBOSUITE_TASKS):
        lines.append(f"| {TASK_LABELS[t]} | {METHOD_LABELS[m]} | {_fmt_rate(s)} | "
                     f"{_num(s.get('task_progress', math.nan), PROGRESS_UNITS[t][1])} {PROGRESS_UNITS[t][0]} | "
                     f"{_num(s['force_mean_n'], '.1f')} ± {_num(s['force_mean_std_n'], '.1f')} | "
                     f"{_num(s['force_peak_median_n'], '.1f')} | {_num(s['tracking_rmse_n'], '.2f')} | "
                     f"{_limited(s)}, {_num(s['force_limit_hits'], '.0f')} |")
    return "\n".join(lines)


def outcome_table(cells) -> str:
    """Per cell, the episodes that ended in each outcome (``keys.OUTCOMES``; ``unrecorded``: results written
    before the outcome column), and how far the failed episodes got: the median of their progress at the end
    (``rollout.task_progress``; a successful episode ends at the task's threshold, so it is left out)."""
    rows = list(_summaries(cells, keys.ALL_TASKS))
    cols = [o for o in (*keys.OUTCOMES, "unrecorded") if any(s["outcomes"].get(o) for _, _, s in rows)]
    lines = ["| Task | Method | " + " | ".join(cols) + " | Failed episodes: progress at the end, median |",
             "|---|---|" + "---|" * (len(cols) + 1)]
    for t, m, s in rows:
        lines.append(f"| {TASK_LABELS[t]} | {METHOD_LABELS[m]} | " + " | ".join(str(s["outcomes"].get(o, 0))
                                                                           for o in cols)
                     + f" | {_failed_progress(t, cells[(t, m)].rows)} |")
    return "\n".join(lines)


def _failed_progress(task: str, rows: list[dict]) -> str:
    """The median over a cell's failed episodes of ``task_progress``, with its unit (``PROGRESS_UNITS``); – where
    the cell did not record it."""
    unit, fmt = PROGRESS_UNITS[task]
    failed = [r.get("task_progress", math.nan) for r in rows if not r["success"]]
    if not failed:
        return "none failed"
    values = [float(v) for v in failed if isinstance(v, (int, float)) and math.isfinite(v)]
    if not values:
        return "–"
    text = format(statistics.median(values), fmt)
    if not text.strip("-0."):   # a median that rounds to zero from below (a drawer pushed 0.1 mm shut) is 0
        text = text.lstrip("-")
    return f"{text} {unit} (n={len(values)})"


def _summaries(cells, tasks):
    """(task, method, summary) of every cell present, tasks in ``tasks`` order, methods in METHODS order."""
    for t in tasks:
        for m in METHODS:
            r = cells.get((t, m))
            if r is not None:
                yield t, m, r.summary()


def _limited(s: dict) -> str:
    """'k/n': the episodes of a cell in which the protective force limit acted (– before the column existed)."""
    return "–" if s["limit_episodes"] is None else f"{s['limit_episodes']}/{s['trials']}"


def _num(x: float, fmt: str) -> str:
    return format(x, fmt) if isinstance(x, (int, float)) and math.isfinite(x) else "–"


def tracking_table(cells) -> str:
    """Per (task, method): force-tracking RMSE over all contact and over the steady pull, chatter, force-limit
    hits and the chunk hand-over steps of p_d and F_d against those inside a chunk (means over episodes;
    evaluation.metrics defines each)."""
    lines = ["| Task | Method | RMSE contact (N) | RMSE steady pull (N) | Chatter > 5 Hz (N^2) | Force limit: "
             "episodes triggered, substeps per episode | p_d step hand-over / inside (mm) | F_d step hand-over / "
             "inside (N) |", "|---|---|---|---|---|---|---|---|"]
    for t, m, s in _summaries(cells, keys.TASKS):
        lines.append(f"| {TASK_LABELS[t]} | {METHOD_LABELS[m]} | {_num(s['tracking_rmse_n'], '.2f')} | "
                     f"{_num(s['steady_rmse_n'], '.2f')} | {_num(s['chatter_n2'], '.2f')} | "
                     f"{_limited(s)}, {_num(s['force_limit_hits'], '.0f')} | {_num(1e3 * s['handover_pd_m'], '.2f')} / "
                     f"{_num(1e3 * s['inside_pd_m'], '.2f')} | {_num(s['handover_fd_n'], '.2f')} / "
                     f"{_num(s['inside_fd_n'], '.2f')} |")
    return "\n".join(lines)


def steady_axes_table(cells) -> str:
    """Per (task, method) with per-axis figures: the steady pull's RMSE and mean of F_d − F on each world axis (N;
    means over episodes). A bias near the RMSE is a standing offset (a pose error against a stiff axis), a small
    one a fluctuation. Empty when no cell records them (results written before the columns)."""
    rows = [(f"{TASK_LABELS[t]} | {METHOD_LABELS[m]}", s) for t, m, s in _summaries(cells, keys.TASKS)]
    return _axes_table("| Task | Method ", rows)


# optional columns of the per-axis table, shown where any row records them (issue 23, session 18): the finger
# targets' steps at hand-overs / inside chunks (rad), the executed p_d's jitter per world axis (mm) and the
# chatter per world axis (N^2, all contact as chatter_n2, not only the steady pull)
_AXES_EXTRA = ((("handover_finger_rad", "inside_finger_rad"), "finger step hand-over / inside (rad)", ".3f", 1.0),
               (("pd_jitter_x_m", "pd_jitter_y_m", "pd_jitter_z_m"), "p_d jitter x / y / z (mm)", ".2f", 1e3),
               (("chatter_x_n2", "chatter_y_n2", "chatter_z_n2"), "chatter x / y / z (N^2)", ".2f", 1.0))


def _axes_table(head: str, rows: list[tuple[str, dict]]) -> str:
    """``rows`` (label cells, summary) with per-axis steady-pull figures, as a table after ``head``; '' if none.
    The ``_AXES_EXTRA`` columns follow where any row has them; tables of older cells stay as they were."""
    rows = [(label, s) for label, s in rows if math.isfinite(s.get("steady_rmse_x_n", math.nan))]
    if not rows:
        return ""
    extra = [c for c in _AXES_EXTRA if any(math.isfinite(s.get(c[0][0], math.nan)) for _, s in rows)]
    n_label = head.count("|")
    lines = [f"{head}| RMSE x / y / z (N) | mean F_d − F x / y / z (N) |" + "".join(f" {c[1]} |" for c in extra),
             "|---" * (n_label + 2 + len(extra)) + "|"]
    for label, s in rows:
        cells = [" / ".join(_num(s[f"steady_rmse_{a}_n"], ".2f") for a in "xyz"),
                 " / ".join(_num(s[f"steady_bias_{a}_n"], "+.2f") for a in "xyz")]
        cells += [" / ".join(_num(s.get(f, math.nan) * scale, fmt) for f in fields) for fields, _, fmt, scale in extra]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _contact_samples(run: RunResults) -> np.ndarray:
    """|F| of every contact sample in the run's traces, else the per-episode mean contact force."""
    vals = []
    for tr in run.traces().values():
        f = np.linalg.norm(tr["force"], axis=1)
        vals.append(f[f > CONTACT_THRESHOLD_N])
    if vals:
        return np.concatenate(vals)
    return np.asarray([r["force_mean_n"] for r in run.rows if math.isfinite(r["force_mean_n"])])


def plot_force_boxes(cells, out: Path) -> Path | None:
    tasks = [t for t in keys.TASKS if any(t == c[0] for c in cells)]
    if not tasks:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.4), squeeze=False)
    for ax, t in zip(axes[0], tasks):
        data, labels = [], []
        for m in METHODS:
            r = cells.get((t, m))
            if r is not None:
                data.append(_contact_samples(r))
                labels.append(m)
        ax.boxplot([d if d.size else np.array([np.nan]) for d in data], showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, fontsize=7)
        ax.set_title(TASK_LABELS[t])
        ax.set_ylabel("contact force |F| (N)")
    return _save(plt, fig, out / "contact_force_boxplot.png")


def plot_drawer_tracking(cells, out: Path) -> Path | None:
    run = cells.get(("drawer", "admitdiff"))
    if run is None:
        return None
    traces = run.traces()
    if not traces:
        return None
    tr = traces[sorted(traces)[0]]
    dt = float(tr["dt"])
    t = np.arange(len(tr["force"])) * dt
    n_sub = keys.SUBSTEPS
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, tr["force"][:, i], label="measured F", lw=1)
        ax.plot(t, tr["force_d"][:, i], label="interpolated F_d (500 Hz)", lw=1)
        ax.plot(t[n_sub - 1::n_sub], tr["force_d"][n_sub - 1::n_sub, i], "o", ms=3, label="desired chunk points (10 Hz)")
        ax.set_ylabel(f"F_{'xyz'[i]} (N)")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Dragging: force tracking (world frame, force by the environment on the hand)")
    return _save(plt, fig, out / "drawer_force_tracking.png")


def plot_door_force_over_time(cells, out: Path, bins: int = 100) -> Path | None:
    runs = [(m, cells[("door", m)]) for m in METHODS if ("door", m) in cells]
    if not runs:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    grid = np.linspace(0, 1, bins)
    plotted = False
    for m, run in runs:
        curves = []
        for tr in run.traces().values():
            f = np.linalg.norm(tr["force"], axis=1)
            if len(f) < 2:
                continue
            curves.append(np.interp(grid, np.linspace(0, 1, len(f)), f))
        if not curves:
            continue
        c = np.stack(curves)
        mu, sd = c.mean(0), c.std(0)
        ax.plot(grid, mu, label=METHOD_LABELS[m])
        ax.fill_between(grid, mu - sd, mu + sd, alpha=0.2)
        plotted = True
    if not plotted:
        plt.close(fig)
        return None
    ax.set_xlabel("normalized episode time")
    ax.set_ylabel("|F| (N)")
    ax.set_title("DoorOpening: contact force mean ± std")
    ax.legend(fontsize=7)
    return _save(plt, fig, out / "door_force_over_time.png")


def teacher_steps_of(run: RunResults) -> int | None:
    """The teacher steps behind a cell's policy, from the export's training record (its meta.json's copy of
    config.json): a student's ``teacher_steps``, a teacher's or DP's own ``steps``; None if not recorded."""
    rec = (run.meta.get("policy_config") or {}).get("training") or {}
    steps = rec.get("teacher_steps") if "teacher" in rec else rec.get("steps")
    return int(steps) if steps is not None else None


def curve_points(runs: list[RunResults]) -> tuple[dict[tuple[str, str], dict[int, RunResults]], list[str]]:
    """The budget curve's cells by (task, method) and teacher steps, and the cells whose steps are unknown."""
    points, unknown = {}, []
    for r in runs:
        n = teacher_steps_of(r)
        if n is None or not (r.task and r.method):
            unknown.append(f"{r.root}: no teacher steps recorded (an export written before exports recorded them)")
            continue
        points.setdefault((r.task, r.method), {})[n] = r
    return points, unknown


def curve_table(runs: list[RunResults], problems: list[str]) -> str:
    """Success (Wilson 95 %) against the teacher's training steps, one row per task and method (issue 18
    item 6: does the budget or the method limit a task?); then the seeds line and the problems met."""
    points, unknown = curve_points(runs)
    steps = sorted({n for p in points.values() for n in p})
    lines = ["| Task | Method | " + " | ".join(f"{n} teacher steps" for n in steps) + " |",
             "|---|---|" + "---|" * len(steps)]
    order = {m: i for i, m in enumerate(METHODS)}
    for (task, method), p in sorted(points.items(), key=lambda kv: (list(TASK_LABELS).index(kv[0][0]),
                                                                       order.get(kv[0][1], 99))):
        cells = [_fmt_rate(p[n].summary()) if n in p else "–" for n in steps]
        lines.append(f"| {TASK_LABELS[task]} | {METHOD_LABELS.get(method, method)} | " + " | ".join(cells) + " |")
    mismatched = seed_problems(runs)
    md = ["\n".join(lines), "", seeds_line(runs, mismatched), ""]
    probs = problems + unknown + mismatched
    if probs:
        md += ["Missing or partial results:", ""] + [f"- {x}" for x in probs] + [""]
    return "\n".join(md)


def plot_budget_curve(runs: list[RunResults], out: Path) -> Path | None:
    """``budget_curve.png``: success (%) with its Wilson 95 % interval against teacher steps, a panel per task."""
    points, _ = curve_points(runs)
    tasks = [t for t in TASK_LABELS if any(t == k[0] for k in points)]
    if not tasks:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.4 * len(tasks), 3.2), squeeze=False)
    for ax, t in zip(axes[0], tasks):
        for (task, method), p in sorted(points.items()):
            if task != t:
                continue
            n = sorted(p)
            s = [p[k].summary() for k in n]
            rate = np.array([100 * x["success_rate"] for x in s])
            lo, hi = (np.array([100 * x["wilson95"][i] for x in s]) for i in (0, 1))
            yerr = np.clip([rate - lo, hi - rate], 0, None)   # 1e-14 below zero at 0 or 100 %
            ax.errorbar(n, rate, yerr=yerr, marker="o", capsize=3,
                        label=METHOD_LABELS.get(method, method))
        ax.set_title(TASK_LABELS[t])
        ax.set_xlabel("teacher training steps")
        ax.set_ylabel("success (%)")
        ax.set_ylim(-5, 105)
        ax.legend(fontsize=7)
    return _save(plt, fig, out / "budget_curve.png")


def check_targets(cells) -> list[str]:
    """The project's goals: AdmitDiff succeeds at least as often as each baseline on every task, and its
    mean contact force is at least 40 % below the average of DP and CP across the tasks."""
    notes = []
    pairs = []
    for t in keys.TASKS:
        ours = cells.get((t, "admitdiff"))
        if ours is None:
            continue
        so = ours.summary()
        for b in ("dp", "cp"):
            base = cells.get((t, b))
            if base is None:
                notes.append(f"{TASK_LABELS[t]}: no {b} run to compare with.")
                continue
            sb = base.summary()
            verdict = "meets" if so["success_rate"] >= sb["success_rate"] else "FALLS SHORT of"
            notes.append(f"{TASK_LABELS[t]}: AdmitDiff {100 * so['success_rate']:.0f}% {verdict} "
                         f"{METHOD_LABELS[b]} {100 * sb['success_rate']:.0f}%.")
        fb = [cells[(t, b)].summary()["force_mean_n"] for b in ("dp", "cp") if (t, b) in cells]
        fb = [x for x in fb if math.isfinite(x)]
        if fb and math.isfinite(so["force_mean_n"]):
            pairs.append((so["force_mean_n"], float(np.mean(fb))))
    if pairs:
        notes.append(force_reduction_note(pairs))
    return notes


def force_reduction(pairs: list[tuple[float, float]]) -> tuple[float, float]:
    """Contact-force reduction (%) of AdmitDiff against the baselines over tasks, from per task (F_ours, F_base)
    (F_base: the mean of DP's and CP's cell means): the mean of the per-task ratios, 100 (1 - mean_t(F_ours /
    F_base)), and the ratio of the means, 100 (1 - mean_t(F_ours) / mean_t(F_base))."""
    ours, base = np.array(pairs, dtype=np.float64).T
    return 100 * (1 - float(np.mean(ours / base))), 100 * (1 - float(ours.mean() / base.mean()))


def force_reduction_note(pairs: list[tuple[float, float]]) -> str:
    mean_of_ratios, ratio_of_means = force_reduction(pairs)
    verdict = "meets" if mean_of_ratios >= 40 else "FALLS SHORT of"
    return (f"Mean contact force reduction vs the average of DP and CP: {mean_of_ratios:.1f}% as the mean over "
            f"{len(pairs)} tasks of 1 - F_AdmitDiff / F_baselines ({verdict} the 40% goal; the paper reports 48.8%); "
            f"{ratio_of_means:.1f}% as 1 - mean(F_AdmitDiff) / mean(F_baselines) (F: a cell's mean over episodes "
            "of the per-episode contact-only mean; F_baselines: the mean of DP's and CP's).")


def find_runs(run_dirs: list[str | Path]) -> tuple[list[RunResults], list[str]]:
    """The evaluation runs under ``run_dirs`` (each one run, or a folder of runs) and the problems met."""
    runs, problems = [], []
    for d in run_dirs:
        p = Path(d)
        if not p.is_dir():
            problems.append(f"{p}: not a folder")
            continue
        # a folder of runs, or one run
        subs = [s for s in sorted(p.iterdir()) if (s / "meta.json").exists() or (s / "episodes.csv").exists()]
        for s in subs or [p]:
            r = RunResults(s)
            problems.extend(r.problems)
            if r.rows or r.meta:
                runs.append(r)
    return runs, problems


def _sampler_note(meta: dict) -> str:
    """`` (DDIM, 16 steps)`` for a DDPM policy's cell (its meta.json's sampler: the export's or the evaluation's
    override); empty for the others (their sampler is their method's)."""
    s = meta.get("sampler") or {}
    if s.get("kind") != "ddpm":
        return ""
    ddpm = s.get("ddpm") or {}
    steps = s.get("num_steps") or ddpm.get("num_inference_steps")
    return f" ({'DDIM' if ddpm.get('inference') == 'ddim' else 'DDPM'}, {steps} steps)"


def cells_table(runs: list[RunResults], problems: list[str]) -> str:
    """One row per results folder, whatever its task and method (an ablation: one export under several
    execution settings): its name, what ran (method, mode, the execution options of its meta.json), success
    with the Wilson interval, force tracking and chatter, the force limit, contact force and outcomes; then
    the seeds line and the problems met."""
    lines = ["| Cell | Method, mode | Execution (points per chunk / ensemble / blend) | Success | RMSE steady pull "
             "(N) | RMSE contact (N) | Chatter > 5 Hz (N^2) | Force limit: episodes, substeps per episode | "
             "Contact force (N) | Outcomes |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(runs, key=lambda r: r.root.name):
        s, ex = r.summary(), r.meta.get("execution") or {}
        run = (f"{ex.get('execute_points', r.meta.get('action_horizon', '?'))} / {ex.get('ensemble') or 'off'} / "
               f"{ex.get('blend_points') or 'off'}{_execution_note(ex, r.meta.get('admittance'))}")
        outcomes = ", ".join(f"{k} {v}" for k, v in s["outcomes"].items())
        lines.append(f"| {r.root.name} | {METHOD_LABELS.get(r.method, r.method)}{_sampler_note(r.meta)}, "
                     f"{r.meta.get('mode', '?')} | {run} | "
                     f"{_fmt_rate(s)} | {_num(s['steady_rmse_n'], '.2f')} | {_num(s['tracking_rmse_n'], '.2f')} | "
                     f"{_num(s['chatter_n2'], '.2f')} | {_limited(s)}, {_num(s['force_limit_hits'], '.0f')} | "
                     f"{_num(s['force_mean_n'], '.1f')} ± {_num(s['force_mean_std_n'], '.1f')} (peak "
                     f"{_num(s['force_peak_median_n'], '.1f')}) | {outcomes} |")
    mismatched = seed_problems(runs)
    md = ["\n".join(lines), ""]
    axes = _axes_table("| Cell ", [(r.root.name, r.summary()) for r in sorted(runs, key=lambda r: r.root.name)])
    if axes:
        md += ["The steady pull per world axis (means over episodes):", "", axes, ""]
    md += [seeds_line(runs, mismatched), ""]
    probs = problems + mismatched
    if probs:
        md += ["Missing or partial results:", ""] + [f"- {p}" for p in probs] + [""]
    return "\n".join(md)


def _execution_note(execution: dict, admittance: dict | None = None) -> str:
    """The execution options of a cell beyond points / ensemble / blend, each as ', ...': 'warm start sigma'
    (``eval --warm-start``), 'tapered' (``--ensemble-taper``), 'mean of K samples' (``--samples K``), 'fingers
    low-passed at f Hz' (``--finger-cutoff``), 'v_d low-passed at f Hz' (the admittance's
    ``feedforward_cutoff_hz``, meta.json's ``admittance``), 'B x / y / z N s/m' and 'K ...' where the admittance's
    damping or stiffness is per axis, 'p_d offset x/y/z mm' (``--pos-offset``); '' for none."""
    notes = [f"warm start {execution['warm_start']:g}"] if execution.get("warm_start") is not None else []
    if execution.get("ensemble_taper"):
        notes.append("tapered")
    if execution.get("samples_per_chunk", 1) != 1:
        notes.append(f"mean of {execution['samples_per_chunk']} samples")
    if execution.get("finger_cutoff_hz") is not None:
        notes.append(f"fingers low-passed at {execution['finger_cutoff_hz']:g} Hz")
    if (admittance or {}).get("feedforward_cutoff_hz") is not None:
        notes.append(f"v_d low-passed at {admittance['feedforward_cutoff_hz']:g} Hz")
    for name, symbol, unit in (("damping", "B", "N s/m"), ("stiffness", "K", "N/m")):
        gains = (admittance or {}).get(name)
        if isinstance(gains, (list, tuple)):   # a scalar is the paper's one gain on every axis
            notes.append(f"{symbol} " + " / ".join(f"{float(g):g}" for g in gains) + f" {unit}")
    if execution.get("pos_offset_m") is not None:
        notes.append("p_d offset " + " / ".join(f"{1000 * v:+g}" for v in execution["pos_offset_m"]) + " mm")
    return "".join(f", {n}" for n in notes)


def tables_markdown(runs: list[RunResults], problems: list[str]) -> str:
    """Every table and figure of a report that comes from the cells' ``episodes.csv`` and ``meta.json`` alone
    (no traces, no paths of this machine): the seeds line, success, contact force, force tracking, outcomes,
    outside benchmarks, the targets and the problems met. ``evaluation.published`` regenerates exactly this
    from the committed per-episode files and compares."""
    mismatched = seed_problems(runs)
    problems = problems + mismatched + duplicate_problems(runs)
    cells = cells_of(runs)
    md = [seeds_line(runs, mismatched), ""]
    if any(t in keys.TASKS for t, _ in cells) or not cells:  # the paper's tasks (robosuite's are apart, below)
        md += ["## Success rate (paper Table II shape; Wilson 95 % interval in brackets)", "", success_table(cells),
               ""]
        md += ["## Contact force (N)", "", "Per cell: the mean over its episodes of each episode's contact-only "
               "mean force, ± the std across episodes of those means, and (in brackets) the median of the episodes' "
               "peak forces (`evaluation.results.force_stats`; episodes without contact are left out).", "",
               force_table(cells), ""]
        md += ["## Force tracking, chatter and chunk hand-overs (means over episodes; – where not measured)", "",
               tracking_table(cells), ""]
        axes = steady_axes_table(cells)
        if axes:
            md += ["## Steady pull per world axis (means over episodes)", "", axes, ""]
    md += ["## How the episodes ended (episodes per outcome)", "", outcome_table(cells), ""]
    if any(t in keys.ROBOSUITE_TASKS for t, _ in cells):
        md += ["## Outside benchmarks: robosuite's own tasks (not in the averages above)", "", outside_table(cells), ""]
    md += ["## Targets", ""]
    md += [f"- {n}" for n in check_targets(cells)] or ["- no AdmitDiff run on the paper's tasks to check"]
    md.append("")
    if problems:
        md += ["## Missing or partial results", ""] + [f"- {p}" for p in problems] + [""]
    return "\n".join(md)


def report_markdown(run_dirs: list[str | Path], out_dir: str | Path, *, videos_per_cell: int | None = None,
                    copy_videos: bool = False, link_prefix: str = "", tables: bool = True) -> str:
    """The report's Markdown text (:func:`tables_markdown`, then the plots and videos; ``tables=False``: the
    plots and videos only, for a file that holds the tables as a generated block); its plots are written to
    ``out_dir``.

    Links point into ``out_dir`` (relative to it), each preceded by ``link_prefix`` (the path from wherever the
    text will live to ``out_dir``, e.g. ``"media/study/"``). ``copy_videos`` copies the linked videos into
    ``out_dir/videos`` (so the folder is self-contained); ``videos_per_cell`` links at most that many videos
    per (task, method)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs, problems = find_runs(run_dirs)
    cells = cells_of(runs)
    md = []
    if tables:
        md += ["# admitdiff evaluation report", "", "Runs: " + ", ".join(f"`{r.root}`" for r in runs), "",
               tables_markdown(runs, problems)]
    for title, path in (("Contact force per task and method", plot_force_boxes(cells, out)),
                        ("Force tracking on Dragging (drawer)", plot_drawer_tracking(cells, out)),
                        ("DoorOpening force over time", plot_door_force_over_time(cells, out))):
        md += [f"## {title}", "",
               f"![{title}]({link_prefix}{path.name})" if path else "_not available: no matching run with traces_", ""]
    md += ["## Rollout videos", ""]
    links = []
    for r in runs:
        for v in r.videos()[:videos_per_cell]:
            if copy_videos:
                dst = out / "videos" / f"{r.task}_{r.method}_{v.name}"
                dst.parent.mkdir(exist_ok=True)
                shutil.copy2(v, dst)
                v = dst
            links.append(f"- {r.task} / {r.method}: [{v.name}]({link_prefix}"
                         f"{Path(os.path.relpath(v.resolve(), out.resolve())).as_posix()})")
    md += links or ["_none recorded (run `admitdiff eval ... --video`)_"]
    md.append("")
    return "\n".join(md)


def build_report(run_dirs: list[str | Path], out_dir: str | Path) -> Path:
    """Write ``out_dir/report.md`` (links relative to it) and its plots; returns the report's path."""
    text = report_markdown(run_dirs, out_dir)
    path = Path(out_dir) / "report.md"
    atomic_write_bytes(path, text.encode())
    return path
