"""Exported policy: a directory with no pickle anywhere (safetensors + JSON), loadable without Lightning.

    <dir>/model.safetensors   the policy's state_dict (network weights AND the normalizer's ranges)
    <dir>/stats.safetensors   the data store's stats dict the normalizer was built from (flat "{key}.{stat}")
    <dir>/config.json         {"format", "version", "method", "sampler", "task", "predicts_force",
                               "policy_config", "obs_spec", "action_layout", "action_dim"}
    <dir>/manifest.json       {"format", "version", "files": {name: {"sha256", "bytes"}}} of the three above,
                               written LAST: an export is complete iff its manifest is there

Loading (``read_export_config``, ``load_export_stats``, ``load_policy``) reads each file once, checks its
SHA-256 against the manifest and parses those same bytes, so what is checked is what is loaded. It refuses,
with a one-line :class:`~admitdiff.errors.UserError` naming the file: a hash mismatch (both hashes), a manifest
that is not byte-for-byte as written, a parse error, a config.json whose summary fields disagree with its
policy_config, weights whose names, shapes or dtypes disagree with the config, and stats that disagree with
the normaliser ranges inside the weights. An export without a manifest (written before the manifest existed)
is refused too: nothing says its files are the ones exported; re-export it (docs/architecture.md).

``check_compatible`` refuses a policy exported for another task, observation set or action layout (the
evaluation side calls it before a rollout).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from torch import Tensor

from admitdiff import keys
from admitdiff.fileio import atomic_write_bytes
from admitdiff.errors import UserError, one_line
from admitdiff.models.config import PolicyConfig
from admitdiff.models.normalizer import MinMaxNormalizer
from admitdiff.models.policy import AdmitDiffPolicy

FORMAT = "admitdiff-policy"
VERSION = 1
MODEL_FILE = "model.safetensors"
STATS_FILE = "stats.safetensors"
CONFIG_FILE = "config.json"
MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "admitdiff-policy-manifest"
EXPORTED_FILES = (CONFIG_FILE, MODEL_FILE, STATS_FILE)


def action_layout() -> dict[str, list[int]]:
    """The action layout of this code (keys.py), as JSON: slice name -> [start, stop]."""
    return {name: [sl.start, sl.stop] for name, sl in keys.ACTION_SLICES.items()}


def _manifest_bytes(files: Mapping[str, bytes]) -> bytes:
    """The manifest's one canonical serialization (the loader re-serializes and compares byte for byte)."""
    entries = {name: {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)} for name, data in files.items()}
    return _canonical_json({"format": MANIFEST_FORMAT, "version": VERSION, "files": entries})


def _canonical_json(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def export_policy(policy: AdmitDiffPolicy, stats: Mapping[str, Tensor], out_dir: str | os.PathLike,
                  task: str | None = None, training: Mapping[str, Any] | None = None) -> Path:
    """Write ``policy`` (use the EMA weights) and ``stats`` to ``out_dir``; returns the directory.
    ``training``: what made the weights (``PolicyModule.training_record``: steps, a student's teacher and its
    steps), kept as config.json's ``training`` entry; evaluations copy config.json into their meta.json.

    Every file is written atomically; the old manifest goes first and the new one last, so a reader never
    takes a half-rewritten export for a complete one."""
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
    if training is not None:
        meta["training"] = dict(training)
    files = {MODEL_FILE: st_save(state, metadata={"format": FORMAT}),
             STATS_FILE: st_save(flat_stats, metadata={"format": FORMAT}),
             CONFIG_FILE: _canonical_json(meta)}
    (out / MANIFEST_FILE).unlink(missing_ok=True)
    for name, data in files.items():
        atomic_write_bytes(out / name, data)
    atomic_write_bytes(out / MANIFEST_FILE, _manifest_bytes(files))
    return out


def is_exported(export_dir: str | os.PathLike) -> bool:
    """True once an export is complete (its manifest, written last, is there); ``load_policy`` verifies it."""
    return (Path(export_dir) / MANIFEST_FILE).is_file()


# ---- verified reading ------------------------------------------------------------------------------------
def _parse_json(path: Path, data: bytes) -> Any:
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserError(f"{path}: not valid JSON ({one_line(err)[:300]})") from None


def read_manifest(export_dir: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """The export's manifest ``{file name: {"sha256", "bytes"}}``, checked to be exactly as written."""
    path = Path(export_dir) / MANIFEST_FILE
    if not path.is_file():
        if (Path(export_dir) / CONFIG_FILE).is_file():
            raise UserError(f"{export_dir}: exported without {MANIFEST_FILE} (before exports were hashed), so nothing "
                            "vouches for its files: re-export it by rerunning its `admitdiff fit` with `--ckpt_path "
                            "<its last.ckpt>` (a checkpoint at max_steps exports without training)")
        raise UserError(f"no exported policy at {export_dir}: {MANIFEST_FILE} missing")
    raw = path.read_bytes()
    meta = _parse_json(path, raw)
    files = meta.get("files") if isinstance(meta, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != MANIFEST_FORMAT or meta.get("version") != VERSION:
        raise UserError(f"{path}: not an {MANIFEST_FORMAT} version {VERSION} manifest")
    if not isinstance(files, dict) or sorted(files) != sorted(EXPORTED_FILES):
        raise UserError(f"{path}: lists {sorted(files) if isinstance(files, dict) else files!r}, "
                        f"expected {sorted(EXPORTED_FILES)}")
    if _canonical_json(meta) != raw:
        raise UserError(f"{path}: not byte-for-byte as written (edited or corrupt)")
    return files


def read_verified(export_dir: str | os.PathLike, name: str, manifest: Mapping[str, Any] | None = None) -> bytes:
    """The bytes of one exported file, after checking size and SHA-256 against the manifest (``manifest``: one
    already read by :func:`read_manifest`)."""
    entry = (manifest if manifest is not None else read_manifest(export_dir))[name]
    path = Path(export_dir) / name
    if not path.is_file():
        raise UserError(f"{path}: missing (listed in {Path(export_dir) / MANIFEST_FILE})")
    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if digest != entry.get("sha256") or len(data) != entry.get("bytes"):
        raise UserError(f"{path}: sha256 {digest} ({len(data)} bytes) but {MANIFEST_FILE} records "
                        f"{entry.get('sha256')} ({entry.get('bytes')} bytes): the file changed after export")
    return data


def _load_safetensors(export_dir: str | os.PathLike, name: str,
                      manifest: Mapping[str, Any] | None = None) -> dict[str, Tensor]:
    path = Path(export_dir) / name
    data = read_verified(export_dir, name, manifest)
    try:
        return st_load(data)
    except Exception as err:  # safetensors raises its own SafetensorError (a bad header, a short buffer)
        raise UserError(f"{path}: unreadable safetensors file ({one_line(err)[:300]})") from None


def read_export_config(export_dir: str | os.PathLike, manifest: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """config.json, verified, with its summary fields checked against its ``policy_config``."""
    path = Path(export_dir) / CONFIG_FILE
    meta = _parse_json(path, read_verified(export_dir, CONFIG_FILE, manifest))
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != VERSION:
        got = (meta.get("format"), meta.get("version")) if isinstance(meta, dict) else type(meta).__name__
        raise UserError(f"{path}: format/version {got!r}, expected {FORMAT!r} version {VERSION}")
    _policy_config(path, meta)
    return meta


def _policy_config(path: Path, meta: Mapping[str, Any]) -> PolicyConfig:
    """The PolicyConfig of config.json; its summary fields must say the same as the config."""
    try:
        cfg = PolicyConfig.from_dict(meta["policy_config"])
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"{path}: bad policy_config ({one_line(err)[:300]})") from None
    derived = {"method": cfg.method, "sampler": cfg.sampler, "predicts_force": cfg.predicts_force,
               "obs_spec": {k: list(v) for k, v in cfg.obs_spec().items()}, "action_dim": keys.ACTION_DIM}
    if cfg.task is not None:
        derived["task"] = cfg.task
    bad = [f"{k}={meta.get(k)!r} (policy_config: {v!r})" for k, v in derived.items() if meta.get(k) != v]
    if bad:
        raise UserError(f"{path}: disagrees with its own policy_config: {'; '.join(bad)}")
    return cfg


def load_export_stats(export_dir: str | os.PathLike, manifest: Mapping[str, Any] | None = None) -> dict[str, Tensor]:
    """stats.safetensors, verified."""
    return _load_safetensors(export_dir, STATS_FILE, manifest)


def _check_state(export_dir: Path, policy: AdmitDiffPolicy, state: Mapping[str, Tensor]) -> None:
    """Weights must match the config's network exactly: the same names, shapes and dtypes."""
    want = policy.state_dict()
    problems = [f"missing {k}" for k in want if k not in state]
    problems += [f"unexpected {k}" for k in state if k not in want]
    problems += [f"{k}: {tuple(state[k].shape)} {state[k].dtype} vs {tuple(v.shape)} {v.dtype}"
                 for k, v in want.items() if k in state and (state[k].shape != v.shape or state[k].dtype != v.dtype)]
    if problems:
        more = f" (+{len(problems) - 3} more)" if len(problems) > 3 else ""
        raise UserError(f"{export_dir / MODEL_FILE}: weights do not fit the network of {CONFIG_FILE} "
                        f"({len(problems)} problems: {'; '.join(problems[:3])}{more})")


def _check_stats(export_dir: Path, policy: AdmitDiffPolicy, stats: Mapping[str, Tensor]) -> None:
    """The normaliser inside the weights must be the one the exported stats give."""
    try:
        ref = MinMaxNormalizer.from_stats(stats, policy.config.normalized_dims()).state_dict()
    except (KeyError, ValueError) as err:
        raise UserError(f"{export_dir / STATS_FILE}: cannot build the normaliser ({one_line(err)[:300]})") from None
    mine = policy.normalizer.state_dict()
    bad = [k for k, v in ref.items() if not torch.allclose(v, mine[k].to(v.dtype), rtol=1e-5, atol=1e-7,
                                                               equal_nan=True)]
    if bad:
        raise UserError(f"{export_dir / STATS_FILE}: disagrees with the normaliser ranges in {MODEL_FILE} "
                        f"at {bad[:3]}")


def load_policy(export_dir: str | os.PathLike, device: torch.device | str = "cpu") -> AdmitDiffPolicy:
    """Rebuild an exported policy (eval mode) from safetensors + JSON only, every file verified."""
    export_dir = Path(export_dir)
    manifest = read_manifest(export_dir)          # read once, checks all three files
    meta = read_export_config(export_dir, manifest)
    if meta["action_layout"] != action_layout():
        raise UserError(f"{export_dir / CONFIG_FILE}: exported action layout {meta['action_layout']} differs "
                        f"from this code's {action_layout()}")
    policy = AdmitDiffPolicy(PolicyConfig.from_dict(meta["policy_config"]))   # validated by read_export_config
    state = _load_safetensors(export_dir, MODEL_FILE, manifest)
    _check_state(export_dir, policy, state)
    policy.load_state_dict(state, strict=True)
    _check_stats(export_dir, policy, load_export_stats(export_dir, manifest))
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
