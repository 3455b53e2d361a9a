"""What a training run keeps so that a rerun of the same command resumes it, at paths fixed by ``run_dir`` alone.

    <run_dir>/checkpoints/last.ckpt   the resume point: the first ModelCheckpoint of conf/trainer/default.yaml
                                      (``every_n_train_steps``, ``save_last``); ``--ckpt_path last`` finds it
    <run_dir>/checkpoints/epoch=*     the history (``every_n_epochs``), same folder
    <run_dir>/tracking.json           {"loggers": {logger class path: version}}: the tracking run (wandb id,
                                      TensorBoard/CSV version folder) a resume continues (written by global
                                      rank 0 only)

A checkpoint also records the fit's world size: a resume with another one is refused (``training.distributed``).

Before this, Lightning put checkpoints under ``<save_dir>/<project>/<tracking run id>/checkpoints``, and every
run got a new id, so ``--ckpt_path last`` never found the killed run's file and silently restarted at step 0.

No Lightning import here: ``admitdiff.pipeline`` asks :func:`last_checkpoint` whether a stage can resume.
"""

from __future__ import annotations

import json
import os
import re
import uuid
from pathlib import Path
from typing import Any

CHECKPOINT_DIR = "checkpoints"
TRACKING_FILE = "tracking.json"
_LAST = re.compile(r"^last(-v\d+)?\.ckpt$")   # ModelCheckpoint's last.ckpt and its version-counter names


def checkpoint_dir(run_dir: str | os.PathLike) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR


def last_checkpoint(run_dir: str | os.PathLike) -> Path | None:
    """The checkpoint ``--ckpt_path last`` resumes from: the newest ``last*.ckpt`` (by mtime, as Lightning
    picks it) in ``<run_dir>/checkpoints``, or None."""
    folder = checkpoint_dir(run_dir)
    if not folder.is_dir():
        return None
    found = [p for p in folder.iterdir() if _LAST.match(p.name) and p.is_file()]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def resume_checkpoint(ckpt_path: str | None, run_dir: str | os.PathLike) -> Path | None:
    """The file a fit with ``ckpt_path`` will load: "last" -> :func:`last_checkpoint`; an existing file ->
    itself; None or anything else -> None (Lightning starts at step 0, or fails on a bad path itself)."""
    if not ckpt_path:
        return None
    if ckpt_path == "last":
        return last_checkpoint(run_dir)
    path = Path(ckpt_path)
    return path if path.is_file() else None


def read_tracking(run_dir: str | os.PathLike) -> dict[str, Any]:
    """Logger class path -> version of the run's tracking (empty when none was recorded or it is unreadable:
    a resume then starts a new tracking run rather than failing)."""
    path = Path(run_dir) / TRACKING_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    loggers = data.get("loggers") if isinstance(data, dict) else None
    return dict(loggers) if isinstance(loggers, dict) else {}


def write_tracking(run_dir: str | os.PathLike, versions: dict[str, Any]) -> None:
    """Record the loggers' versions (atomic write) for the next resume of this run."""
    from admitdiff.fileio import atomic_write_bytes

    Path(run_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(Path(run_dir) / TRACKING_FILE,
                        json.dumps({"loggers": versions}, indent=1, sort_keys=True).encode())


def new_wandb_id() -> str:
    """A fresh wandb run id (8 lowercase hex characters: wandb's own ids are 8 lowercase alphanumerics)."""
    return uuid.uuid4().hex[:8]


def checkpoint_step(path: str | os.PathLike) -> int:
    """``global_step`` (optimizer steps) stored in a Lightning checkpoint."""
    import torch

    return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["global_step"])


def checkpoint_world_size(path: str | os.PathLike) -> int | None:
    """The world size (processes) of the fit that wrote a checkpoint (``training.distributed``); None for a
    checkpoint written before it was recorded."""
    import torch

    from admitdiff.training.distributed import WORLD_SIZE_CKPT_KEY

    value = torch.load(path, map_location="cpu", weights_only=True, mmap=True).get(WORLD_SIZE_CKPT_KEY)
    return None if value is None else int(value)
