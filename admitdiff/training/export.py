"""Exported policy: a directory with no pickle anywhere (safetensors + JSON), loadable without Lightning.

    <dir>/model.safetensors   the policy's state_dict (network weights AND the normalizer's ranges)
    <dir>/stats.safetensors   the data store's stats dict the normalizer was built from (flat "{key}.{stat}")
    <dir>/config.json         {"format", "version", "method", "sampler", "task", "predicts_force",
                               "policy_config", "obs_spec", "action_layout", "action_dim"}

``load_policy(dir)`` rebuilds the policy in eval mode. ``check_compatible`` refuses a policy exported for
another task, observation set or action layout (the evaluation side calls it before a rollout).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from safetensors.torch import load_file, save_file
from torch import Tensor

from admitdiff import keys
from admitdiff.models.config import PolicyConfig
from admitdiff.models.policy import AdmitDiffPolicy

FORMAT = "admitdiff-policy"
VERSION = 1
MODEL_FILE = "model.safetensors"
STATS_FILE = "stats.safetensors"
CONFIG_FILE = "config.json"


def action_layout() -> dict[str, list[int]]:
    """The action layout of this code (keys.py), as JSON: slice name -> [start, stop]."""
    return {name: [sl.start, sl.stop] for name, sl in keys.ACTION_SLICES.items()}


def _atomic_write(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def export_policy(policy: AdmitDiffPolicy, stats: Mapping[str, Tensor], out_dir: str | os.PathLike,
                  task: str | None = None) -> Path:
    """Write ``policy`` (use the EMA weights) and ``stats`` to ``out_dir``; returns the directory."""
    if not policy.normalizer.is_fitted:
        raise RuntimeError("export_policy: the policy's normalizer is not fitted (call policy.set_stats(stats))")
    cfg = policy.config
    task = task if task is not None else cfg.task
    if cfg.task is not None and task != cfg.task:
        raise ValueError(f"export_policy: task={task!r} but the policy config says task={cfg.task!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().to("cpu").contiguous().clone() for k, v in policy.state_dict().items()}
    flat_stats = {str(k): torch.as_tensor(v).detach().to("cpu").contiguous().clone() for k, v in stats.items()}
    meta = {
        "format": FORMAT, "version": VERSION,
        "method": cfg.method, "sampler": cfg.sampler, "task": task, "predicts_force": cfg.predicts_force,
        "policy_config": cfg.to_dict(),
        "obs_spec": {k: list(v) for k, v in cfg.obs_spec().items()},
        "action_layout": action_layout(), "action_dim": keys.ACTION_DIM,
    }
    _atomic_write(out / MODEL_FILE, lambda p: save_file(state, p, metadata={"format": FORMAT}))
    _atomic_write(out / STATS_FILE, lambda p: save_file(flat_stats, p, metadata={"format": FORMAT}))
    _atomic_write(out / CONFIG_FILE, lambda p: Path(p).write_text(json.dumps(meta, indent=2, sort_keys=True)))
    return out


def read_export_config(export_dir: str | os.PathLike) -> dict[str, Any]:
    path = Path(export_dir) / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no exported policy at {export_dir}: {CONFIG_FILE} missing")
    meta = json.loads(path.read_text())
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise ValueError(f"{path}: format {meta.get('format')!r} version {meta.get('version')!r}, "
                         f"expected {FORMAT!r} version {VERSION}")
    return meta


def load_export_stats(export_dir: str | os.PathLike) -> dict[str, Tensor]:
    return load_file(str(Path(export_dir) / STATS_FILE))


def load_policy(export_dir: str | os.PathLike, device: torch.device | str = "cpu") -> AdmitDiffPolicy:
    """Rebuild an exported policy (eval mode) from safetensors + JSON only."""
    meta = read_export_config(export_dir)
    if meta["action_layout"] != action_layout():
        raise ValueError(f"{export_dir}: exported action layout {meta['action_layout']} differs from this "
                         f"code's {action_layout()}")
    policy = AdmitDiffPolicy(PolicyConfig.from_dict(meta["policy_config"]))
    state = load_file(str(Path(export_dir) / MODEL_FILE))
    policy.load_state_dict(state, strict=True)
    return policy.to(device).eval()


def check_compatible(config: PolicyConfig | AdmitDiffPolicy | Mapping[str, Any], task: str,
                     obs_spec: Mapping[str, Sequence[int]],
                     layout: Mapping[str, Sequence[int]] | None = None) -> None:
    """Raise ``ValueError`` naming every mismatch between a policy and the environment it is about to drive.

    config    the policy, its PolicyConfig, or an export's ``config.json`` dict (then its action layout is
              checked too)
    task      the environment's task
    obs_spec  the environment's observation keys -> per-step shapes; every key the policy reads must be
              there with the same shape (extra keys are fine)
    layout    the environment's action layout (name -> [start, stop]); default: this code's keys.py
    """
    exported_layout = None
    if isinstance(config, AdmitDiffPolicy):
        config = config.config
    elif isinstance(config, Mapping):
        exported_layout = config.get("action_layout")
        config = PolicyConfig.from_dict(config["policy_config"]) if "policy_config" in config \
            else PolicyConfig.from_dict(config)
    problems = []
    if config.task is not None and config.task != task:
        problems.append(f"task: policy trained for {config.task!r}, environment is {task!r}")
    env_spec = {k: tuple(v) for k, v in obs_spec.items()}
    for key, shape in config.obs_spec().items():
        if key not in env_spec:
            problems.append(f"observation {key!r}: the policy needs shape {shape}, the environment has no such key "
                            f"(it provides {sorted(env_spec)})")
        elif env_spec[key] != tuple(shape):
            problems.append(f"observation {key!r}: policy expects shape {tuple(shape)}, environment gives "
                            f"{env_spec[key]}")
    want = {k: list(v) for k, v in (layout or action_layout()).items()}
    if exported_layout is not None and {k: list(v) for k, v in exported_layout.items()} != want:
        problems.append(f"action layout: policy exported with {dict(exported_layout)}, environment uses {want}")
    if problems:
        raise ValueError("incompatible policy:\n  " + "\n  ".join(problems))
