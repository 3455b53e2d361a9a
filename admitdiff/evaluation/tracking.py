"""Evaluation results into the tracking backends that training logs to: wandb (offline unless ``WANDB_MODE``
says otherwise), TensorBoard or CSV.

Per (task, method) cell: the success rate with its Wilson 95 % interval, the contact-force statistics, the
force box plot and the drawer force-tracking plot as images (the report's own figures), and one episode video
per method (wandb: the mp4; TensorBoard has no mp4 support without moviepy, so it gets a strip of frames).
Scalars are named ``eval/<task>/<method>/<metric>``; a study's cells all go into one tracking run.

    log_evaluation(["results/drawer_admitdiff", "results/drawer_dp"], backend="tensorboard",
                   save_dir="runs/eval-tracking", name="drawer")
"""

from __future__ import annotations

import csv
import math
import os
import uuid
from pathlib import Path
from typing import Iterable

import numpy as np

from admitdiff.errors import UserError
from admitdiff.evaluation.results import RunResults

BACKENDS = ("wandb", "tensorboard", "csv", "none")
SCALARS = ("success_rate", "success_lo", "success_hi", "trials", "force_mean_n", "force_mean_std_n",
           "force_within_std_n", "force_peak_n", "force_peak_median_n", "tracking_rmse_n", "duration_s")
STRIP_FRAMES = 6   # frames of the TensorBoard stand-in for a video


def cell_scalars(run: RunResults) -> dict[str, float]:
    """The logged numbers of one results folder (``summarize``'s, the interval split in two)."""
    s = run.summary()
    lo, hi = s["wilson95"]
    out = {k: float(s[k]) for k in SCALARS if k in s}
    out.update(success_lo=float(lo), success_hi=float(hi))
    return {f"eval/{run.task}/{run.method}/{k}": v for k, v in out.items() if not math.isnan(v)}


def _figures(runs: list[RunResults], out: Path) -> dict[str, Path]:
    from admitdiff.evaluation.report import cells_of, plot_door_force_over_time, plot_drawer_tracking, plot_force_boxes

    cells = cells_of(runs)
    out.mkdir(parents=True, exist_ok=True)
    figs = {"eval/force_boxes": plot_force_boxes(cells, out), "eval/drawer_force_tracking":
            plot_drawer_tracking(cells, out), "eval/door_force_over_time": plot_door_force_over_time(cells, out)}
    return {k: p for k, p in figs.items() if p is not None}


def _read_png(path: Path) -> np.ndarray:
    import imageio.v2 as imageio

    img = np.asarray(imageio.imread(path))
    return img[..., :3] if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)   # (H, W, 3) uint8


def _frame_strip(video: Path, n: int = STRIP_FRAMES) -> np.ndarray:
    """(H, n W, 3) uint8: ``n`` frames spread over the episode, side by side."""
    import imageio.v2 as imageio

    frames = [np.asarray(f) for f in imageio.mimread(video, memtest=False)]
    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    return np.concatenate([frames[i][..., :3] for i in idx], axis=1)


def log_evaluation(results: Iterable[str | Path], *, backend: str = "wandb", save_dir: str | Path,
                   name: str = "eval", project: str = "admitdiff") -> Path | None:
    """Log every results folder under ``results`` (cells, or folders of cells) to ``backend``; returns the
    folder the backend wrote (None for ``none``)."""
    if backend not in BACKENDS:
        raise UserError(f"unknown tracking backend {backend!r}; choices are {list(BACKENDS)}")
    if backend == "none":
        return None
    from admitdiff.evaluation.report import find_runs

    runs, _ = find_runs(list(results))
    if not runs:
        raise UserError(f"no evaluation results to log in {[str(r) for r in results]}")
    save_dir = Path(save_dir)
    save_dir.mkdir(parents=True, exist_ok=True)
    scalars = {k: v for r in runs for k, v in cell_scalars(r).items()}
    figures = _figures(runs, save_dir / "figures")
    videos = {f"eval/{r.task}/{r.method}/video": v[0] for r in runs if (v := r.videos())}
    writer = {"wandb": _log_wandb, "tensorboard": _log_tensorboard, "csv": _log_csv}[backend]
    return writer(save_dir, name, project, scalars, figures, videos)


def _log_wandb(save_dir, name, project, scalars, figures, videos) -> Path:
    import wandb

    os.environ.setdefault("WANDB_MODE", "offline")
    # a run of its own, whatever an earlier run in this process (a training's logger) left in wandb's settings
    run = wandb.init(project=project, name=name, dir=str(save_dir), job_type="eval", reinit="finish_previous",
                     id=uuid.uuid4().hex[:8], resume="never")
    media = {k: wandb.Image(str(p)) for k, p in figures.items()}
    media.update({k: wandb.Video(str(p), format="mp4") for k, p in videos.items()})
    run.log({**scalars, **media}, step=0)
    run.summary.update(scalars)
    folder = Path(run.dir).parent
    run.finish()
    return folder


def _log_tensorboard(save_dir, name, project, scalars, figures, videos) -> Path:
    from torch.utils.tensorboard import SummaryWriter

    log_dir = save_dir / "tensorboard" / name
    w = SummaryWriter(log_dir=str(log_dir))
    for k, v in scalars.items():
        w.add_scalar(k, v, 0)
    for k, p in figures.items():
        w.add_image(k, _read_png(p), 0, dataformats="HWC")
    for k, p in videos.items():
        w.add_image(k + "_frames", _frame_strip(p), 0, dataformats="HWC")
    w.close()
    return log_dir


def _log_csv(save_dir, name, project, scalars, figures, videos) -> Path:
    """``<save_dir>/csv/<name>/metrics.csv`` (metric, value) and ``media.csv`` (key, path): CSV has no images."""
    folder = save_dir / "csv" / name
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "metrics.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["metric", "value"])
        wr.writerows(sorted(scalars.items()))
    with open(folder / "media.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["key", "path"])
        wr.writerows(sorted((k, str(Path(p).resolve())) for k, p in {**figures, **videos}.items()))
    return folder
