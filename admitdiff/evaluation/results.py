"""The results folder of one evaluation run (one task x one method), written by ``admitdiff eval``.

    results/<run>/
        meta.json          task, method, mode, policy dir, seeds, trials, commit, wall time, versions
        episodes.csv       one row per episode: seed, success, duration, contact-force stats, RMSE (all contact
                           and steady pull), jerk, latency, chatter, force-limit hits, chunk hand-over steps,
                           task progress, outcome (success, time-out or the task's failure: ``keys.OUTCOMES``)
        summary.json       aggregates: success rate with its Wilson 95 % interval, force figures across episodes
                           (``force_stats``), RMSE
        traces/ep_<seed>.npz   500 Hz traces: force, force_d, pos_d, pos_cmd, pos (each (T, 3)), dt
        videos/ep_<seed>.mp4   global-camera rollout videos (with --video)

Every file is written atomically (temp file + rename), so an interrupted run leaves whole files only.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from admitdiff.fileio import atomic_write_bytes
from admitdiff.evaluation.metrics import wilson_interval

EPISODE_FIELDS = ("seed", "success", "duration_s", "contact_fraction", "force_mean_n", "force_std_n",
                  "force_peak_n", "tracking_rmse_n", "jerk_rms", "latency_ms_p50")
# issue 23: steady-pull tracking, chatter, force-limit hits, chunk hand-over steps (evaluation.metrics);
# absent from results written before them, so they are read and summarized as NaN there
TRACKING_FIELDS = ("steady_rmse_n", "steady_fraction", "chatter_n2", "force_limit_hits", "handover_pd_m",
                   "inside_pd_m", "handover_fd_n", "inside_fd_n")
# the steady pull per world axis: RMSE and mean of F_d - F (N); absent (NaN) from results written before them
AXIS_FIELDS = tuple(f"steady_{k}_{a}_n" for k in ("rmse", "bias") for a in "xyz")
TRACKING_FIELDS = TRACKING_FIELDS + AXIS_FIELDS
# the finger targets' steps at chunk hand-overs and inside chunks in contact (rad); NaN in results before them
FINGER_FIELDS = ("handover_finger_rad", "inside_finger_rad")
# the executed p_d's point-to-point wobble in contact per world axis (metrics.command_jitter, m); NaN before it
JITTER_FIELDS = ("pd_jitter_x_m", "pd_jitter_y_m", "pd_jitter_z_m")
# the chatter per world axis (metrics.chatter_axes, N^2; they sum to chatter_n2); NaN before it
CHATTER_FIELDS = ("chatter_x_n2", "chatter_y_n2", "chatter_z_n2")
TRACKING_FIELDS = TRACKING_FIELDS + FINGER_FIELDS + JITTER_FIELDS + CHATTER_FIELDS
# how far the task got at the episode's end (rollout.task_progress: drawer opening m, door hinge rad,
# insertion depth m, wipe's erased and draw's inked fraction (NaN in their cells before session 23),
# robosuite:door hinge rad, robosuite:wipe fraction of the markers wiped); NaN where none
PROGRESS_FIELDS = ("task_progress",)
# how the episode ended (keys.OUTCOMES; rollout.episode_outcome); "" in results written before it
OUTCOME_FIELDS = ("outcome",)
EPISODE_FIELDS = EPISODE_FIELDS + TRACKING_FIELDS + PROGRESS_FIELDS + OUTCOME_FIELDS
METHODS = ("dp", "cp", "admitdiff_wo_fc", "admitdiff")
METHOD_LABELS = {"dp": "Diffusion policy", "cp": "Consistency policy", "admitdiff_wo_fc": "AdmitDiff w/o FC",
                 "admitdiff": "AdmitDiff (ours)"}


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_json_default) + "\n").encode())


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def write_episodes_csv(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(EPISODE_FIELDS), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_bytes(path, buf.getvalue().encode())


def read_episodes_csv(path: Path) -> list[dict]:
    out = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = {}
            for k, v in r.items():
                if k == "success":
                    row[k] = v in ("True", "true", "1")
                elif k in OUTCOME_FIELDS:
                    row[k] = v
                elif k == "seed":
                    row[k] = int(v)
                else:
                    row[k] = float(v) if v not in ("", "nan") else math.nan
            out.append(row)
    return out


def write_traces(path: Path, dt: float, **traces: np.ndarray) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, dt=np.float64(dt), **{k: np.asarray(v, np.float32) for k, v in traces.items()})
    atomic_write_bytes(path, buf.getvalue())


def _finite(xs) -> np.ndarray:
    a = np.asarray([x for x in xs if x is not None], dtype=np.float64)
    return a[np.isfinite(a)]


def _nanmean(xs) -> float:
    a = _finite(xs)
    return float(a.mean()) if a.size else math.nan


def force_stats(rows: list[dict]) -> dict:
    """A cell's contact-force figures from its episodes (each episode's contact-only mean / std / peak, N; an
    episode without contact has none and is left out):

    - ``force_mean_n``: the mean over episodes of the per-episode means;
    - ``force_mean_std_n``: the std ACROSS episodes of those per-episode means (ddof 1; NaN below 2 episodes):
      how much the cell's episodes differ, the "± std" of the tables;
    - ``force_within_std_n``: the mean over episodes of each episode's own std (how much the force varies
      inside an episode);
    - ``force_peak_n`` / ``force_peak_median_n``: the mean / median of the per-episode peaks;
    - ``force_episodes``: the episodes with contact the figures are over."""
    means = _finite(r["force_mean_n"] for r in rows)
    peaks = _finite(r["force_peak_n"] for r in rows)
    return {"force_mean_n": float(means.mean()) if means.size else math.nan,
            "force_mean_std_n": float(means.std(ddof=1)) if means.size >= 2 else math.nan,
            "force_within_std_n": _nanmean(r["force_std_n"] for r in rows),
            "force_peak_n": float(peaks.mean()) if peaks.size else math.nan,
            "force_peak_median_n": float(np.median(peaks)) if peaks.size else math.nan,
            "force_episodes": int(means.size)}


def summarize(rows: list[dict]) -> dict:
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    lo, hi = wilson_interval(k, n) if n else (0.0, 1.0)
    return {
        "trials": n, "successes": k, "success_rate": k / n if n else math.nan,
        "wilson95": [lo, hi],
        **force_stats(rows),
        "tracking_rmse_n": _nanmean(r["tracking_rmse_n"] for r in rows),
        "jerk_rms": _nanmean(r["jerk_rms"] for r in rows),
        "latency_ms_p50": _nanmean(r["latency_ms_p50"] for r in rows),
        "duration_s": _nanmean(r["duration_s"] for r in rows),
        **{k: _nanmean(r.get(k, math.nan) for r in rows) for k in TRACKING_FIELDS + PROGRESS_FIELDS},
        "outcomes": outcome_counts(rows),
        "limit_episodes": limit_episodes(rows),
    }


def limit_episodes(rows: list[dict]) -> int | None:
    """Episodes in which the protective force limit acted at least once (``force_limit_hits`` > 0): the same
    limit for every execution mode (``control.admittance_numba.apply_limits``); None for results written
    before the column."""
    hits = [r.get("force_limit_hits", math.nan) for r in rows]
    if not hits or not all(isinstance(h, (int, float)) and math.isfinite(h) for h in hits):
        return None
    return sum(h > 0 for h in hits)


def outcome_counts(rows: list[dict]) -> dict[str, int]:
    """Episodes per outcome (``keys.OUTCOMES`` order; ``unrecorded``: results written before the column)."""
    from admitdiff.keys import OUTCOMES

    seen = [r.get("outcome") or "unrecorded" for r in rows]
    return {o: seen.count(o) for o in (*OUTCOMES, "unrecorded") if o in seen}


class RunResults:
    """A read view of one results folder; tolerant: what is missing is listed in ``problems``."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.problems: list[str] = []
        self.meta: dict = {}
        self.rows: list[dict] = []
        self._summary: dict | None = None
        meta = self.root / "meta.json"
        if meta.is_file():
            try:
                self.meta = json.loads(meta.read_text())
            except json.JSONDecodeError as e:
                self.problems.append(f"{meta}: unreadable ({e})")
        else:
            self.problems.append(f"{meta}: missing")
        eps = self.root / "episodes.csv"
        if eps.is_file():
            try:
                self.rows = read_episodes_csv(eps)
            except (ValueError, KeyError, csv.Error) as e:
                self.problems.append(f"{eps}: unreadable ({e})")
        else:
            self.problems.append(f"{eps}: missing")
        want = self.meta.get("trials")
        if want is not None and self.rows and len(self.rows) < int(want):
            self.problems.append(f"{eps}: partial ({len(self.rows)} of {want} episodes)")

    @property
    def task(self) -> str | None:
        return self.meta.get("task")

    @property
    def method(self) -> str | None:
        return self.meta.get("method")

    def summary(self) -> dict:
        """:func:`summarize` of the rows, computed once (every table of a report reads it)."""
        if self._summary is None:
            self._summary = summarize(self.rows)
        return self._summary

    def traces(self) -> dict[int, dict[str, np.ndarray]]:
        out = {}
        for p in sorted((self.root / "traces").glob("ep_*.npz")):
            try:
                with np.load(p) as z:
                    out[int(p.stem.split("_")[1])] = {k: z[k] for k in z.files}
            except (OSError, ValueError) as e:
                self.problems.append(f"{p}: unreadable ({e})")
        return out

    def videos(self) -> list[Path]:
        return sorted((self.root / "videos").glob("*.mp4"))


def seed_problems(runs: list[RunResults]) -> list[str]:
    """What breaks the same-seeds rule in a set of results folders: for every task, all its cells must have been
    evaluated on the same split and the same world seeds, in the same order (each cell's ``episodes.csv``); a
    cell that differs is named with what differs."""
    problems, by_task = [], {}
    for r in runs:
        if r.task is not None and r.rows:
            by_task.setdefault(r.task, []).append(r)
    for task, cells in sorted(by_task.items()):
        ref = cells[0]
        for c in cells[1:]:
            if c.meta.get("split", "dev") != ref.meta.get("split", "dev"):
                problems.append(f"{task}: {c.root} is on the {c.meta.get('split', 'dev')} split, {ref.root} on "
                                f"the {ref.meta.get('split', 'dev')} split")
            elif [x["seed"] for x in c.rows] != [x["seed"] for x in ref.rows]:
                problems.append(f"{task}: {c.root} ran other world seeds than {ref.root}")
    return problems


def seeds_line(runs: list[RunResults], mismatched: list[str] | None = None) -> str:
    """One sentence on the evaluation seeds of ``runs``, read from their files (the split, the evaluation seed,
    the trials, and whether every method of a task ran the same world seeds; ``mismatched``: their
    :func:`seed_problems` when the caller has them already)."""
    if not runs:
        return "Seeds: no evaluation results."
    splits = sorted({r.meta.get("split", "dev") for r in runs})
    seeds = sorted({r.meta.get("seed") for r in runs if r.meta.get("seed") is not None})
    trials = sorted({len(r.rows) for r in runs})
    mismatched = seed_problems(runs) if mismatched is None else mismatched
    same = "every method of a task ran the same world seeds" if not mismatched else \
        "NOT every method of a task ran the same world seeds (see the report's problems)"
    return (f"Seeds: evaluation split {'/'.join(splits)} (dev: even world seeds, test: odd, held out), evaluation "
            f"seed {'/'.join(map(str, seeds)) or '?'}, {'/'.join(map(str, trials))} episodes per cell; {same} "
            "(each cell's episodes.csv). Demonstrations use world seeds 0..episodes-1 per task.")
