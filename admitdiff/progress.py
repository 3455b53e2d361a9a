"""One overall progress line for a multi-stage job (``admitdiff demo``, ``tools/reproduce.py``).

Each stage has a weight: its expected duration in seconds on the 2-core machine the presets were sized on
(:func:`stage_weight`). The line shows the stages done, the elapsed time and tqdm's estimate of the time
left, which scales the remaining weights by the rate measured so far, so it adapts to a faster or slower
machine after the first stage::

    [drawer] training dp (2000 steps) [4/10] | 05:12 elapsed, ~09:40 left

Stages print one line each as they start (``log``), so the output reads as a log in a file and as a live
line in a terminal.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
import warnings
from dataclasses import dataclass

# expected seconds per unit on a quiet 2-core CPU at the demo preset's network size (docs/results.md timings)
COLLECT_S_PER_EPISODE = 4.0
TRAIN_S_PER_STEP = {"teacher": 0.09, "student": 0.42, "dp": 0.075}
EVAL_S_PER_TRIAL = {"dp": 17.0, "student": 4.0}


@dataclass(frozen=True)
class Stage:
    label: str           # e.g. "[drawer] training dp (2000 steps)"
    weight_s: float      # expected seconds


def stage_weight(kind: str, *, n: int, workers: int = 1, method: str = "") -> float:
    """Expected seconds of a stage: ``kind`` collect (n episodes), train (n steps of the run ``method``) or
    eval (n trials of the cell ``method``), with ``workers`` processes."""
    w = max(1, workers)
    if kind == "collect":
        return COLLECT_S_PER_EPISODE * n / w
    if kind == "train":   # method: a training run (admitdiff_teacher, cp_student, dp, ...)
        return TRAIN_S_PER_STEP["dp" if method == "dp" else method.rsplit("_", 1)[-1]] * n
    if kind == "eval":    # method: an evaluation cell (dp, cp, admitdiff_wo_fc, admitdiff); all but DP are students
        return EVAL_S_PER_TRIAL["dp" if method == "dp" else "student"] * n / w
    raise ValueError(f"stage_weight: unknown kind {kind!r}")


class StudyProgress:
    """An overall bar over ``stages``; ``with progress.stage(s):`` around each stage's work, or
    :meth:`begin` / :meth:`end` around stages that run side by side (``admitdiff.schedule``)."""

    def __init__(self, stages: list[Stage], desc: str = "study", log=print, enabled: bool = True):
        from tqdm import tqdm

        self.stages = stages
        self.started = self.done = 0
        self.finished_s = 0.0      # the weights of the stages done
        self.running: list[str] = []
        self.t0 = time.perf_counter()
        self.total_s = sum(s.weight_s for s in stages)
        # a live line in a terminal; in a log file (CI) the per-stage lines below say the same, once each
        self.enabled = enabled and bool(stages) and sys.stderr.isatty()
        self.bar = tqdm(total=self.total_s or 1.0, desc=desc, disable=not self.enabled, leave=True,
                        bar_format="{desc} | {elapsed} elapsed, ~{remaining} left")
        # with a live bar, messages go above it (tqdm.write) instead of breaking its line
        self.log = self.bar.write if self.enabled and log is print else log

    @contextlib.contextmanager
    def stage(self, s: Stage):
        self.begin(s)
        yield
        self.end(s)

    def begin(self, s: Stage) -> None:
        self.started += 1
        self.log(f"{s.label}: stage {self.started}/{len(self.stages)}, {hms(time.perf_counter() - self.t0)} "
                 f"elapsed, ~{hms(self.remaining_s())} left")
        self.running.append(s.label)
        self._describe()

    def end(self, s: Stage) -> None:
        self.done += 1
        self.finished_s += s.weight_s
        self.running.remove(s.label)
        self._describe()
        self.bar.update(s.weight_s)

    def _describe(self) -> None:
        self.bar.set_description_str(f"{' + '.join(self.running) or 'done'} [{self.started}/{len(self.stages)}]")

    def remaining_s(self) -> float:
        """Weights left, scaled by the measured rate (seconds per weight second) once a stage is done; with
        stages side by side the rate measures that too."""
        rate = (time.perf_counter() - self.t0) / self.finished_s if self.finished_s > 0 else 1.0
        return (self.total_s - self.finished_s) * rate

    def close(self) -> None:
        self.bar.close()


def hms(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


# Third-party messages a user of `admitdiff demo` can do nothing about (the demo's own settings cause them).
_QUIET_WARNINGS = (
    r".*isinstance\(treespec, LeafSpec\).*",             # lightning's pytree shim on torch 2.14
    r"The number of training batches .* is smaller than the logging interval.*",
    r"Found \d+ module\(s\) in eval mode at the start of training.*",   # EMA / teacher copies are eval on purpose
    r".*WeightUpdaterBase is deprecated.*",              # torchrl's collector internals
    r".*does not have many workers which may be a bottleneck.*",
    r".*LightningCLI's args parameter is intended to run from within Python.*",
)


def quiet_third_party() -> None:
    """Silence the third-party warnings and info lines listed here (Lightning's tips, GPU/TPU lines, model
    summaries stay in each run's logs); admitdiff's own warnings still show."""
    import lightning.pytorch  # noqa: F401  (it sets its loggers to INFO when imported: import it first)

    for pattern in _QUIET_WARNINGS:
        warnings.filterwarnings("ignore", message=pattern)
    for name in ("lightning.pytorch", "lightning.fabric", "lightning", "torchrl"):   # torchrl: storage info lines
        logging.getLogger(name).setLevel(logging.WARNING)
