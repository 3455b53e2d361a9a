"""Normalisation statistics of a store, saved next to it as ``stats.safetensors`` (no pickle).

Format (what ``admitdiff.models.normalizer`` consumes): a flat ``dict[str, Tensor]`` with, for every key,
``"{key}.min"``, ``"{key}.max"``, ``"{key}.mean"``, ``"{key}.std"``, each float32 of shape (D,), per dimension
over every step of the selected episodes (successful ones by default). A key whose per-step shape has several
axes is flattened to D = their product. ``std`` is the population standard deviation (correction 0), computed
in float64; constant dimensions have ``std == 0`` and ``min == max`` (the normaliser decides how to guard
them). Image keys (uint8 (C, H, W)) get PER-CHANNEL stats instead, in [0, 1] units (the pixel / 255) over every
pixel of every step, D = C: the image encoders normalise with their mean and std. For the action, the per-dimension
stats already give each slice of ``keys.ACTION_SLICES``; :func:`slice_stats` cuts them out.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import torch
from safetensors import safe_open
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from torch import Tensor

from admitdiff import keys
from admitdiff.data.store import IMAGE_KEYS, MANIFEST_FILE, STATS_FILE, EpisodeStore, StoreCorruptError
from admitdiff.fileio import atomic_write_bytes
from admitdiff.errors import one_line

__all__ = ["compute_stats", "save_stats", "load_stats", "slice_stats", "stats_problem", "STAT_NAMES"]

STAT_NAMES = ("min", "max", "mean", "std")


def _default_keys(store: EpisodeStore) -> list[str]:
    schema = store.schema or {}
    return [k for k, spec in schema.items()
            if k in IMAGE_KEYS or spec["dtype"].startswith(("float", "bfloat"))]


def _as_rows(key: str, x: Tensor) -> Tensor:
    """One episode's values of ``key`` as float64 rows (N, D): (T, D) for a low-dim key; for an image
    (T, C, H, W) uint8, every pixel a row of its C channels in [0, 1]."""
    if key in IMAGE_KEYS:
        return x.movedim(1, -1).reshape(-1, x.shape[1]).to(torch.float64) / 255.0   # (T*H*W, C)
    return x.reshape(x.shape[0], -1).to(torch.float64)                               # (T, D)


def compute_stats(store: EpisodeStore, stat_keys: Sequence[str] | None = None, *, include_failed: bool = False,
                  episodes: Sequence[int] | None = None, save: bool = True) -> dict[str, Tensor]:
    """Per-dimension min/max/mean/std of ``stat_keys`` (default: every float per-step key, and images per channel).

    Computed over the successful episodes (``include_failed`` adds the failed ones; ``episodes`` picks an
    explicit list) and, with ``save``, written atomically to ``<root>/stats.safetensors``.
    """
    schema = store.schema or {}
    stat_keys = list(stat_keys) if stat_keys is not None else _default_keys(store)
    if not stat_keys:
        raise ValueError(f"no keys to compute stats for in {store.root} (schema keys: {sorted(schema)})")
    for key in stat_keys:
        if key not in schema:
            raise KeyError(f"key {key!r} is not in the store at {store.root}; available: {sorted(schema)}")
        if key not in IMAGE_KEYS and not schema[key]["dtype"].startswith(("float", "bfloat")):
            raise ValueError(f"no stats for {key!r}: not a float key or a camera image ({schema[key]['dtype']})")
    indices = list(episodes) if episodes is not None else store.episode_indices(None if include_failed else True)
    if not indices:
        raise ValueError(f"no episodes to compute stats from in {store.root} (include_failed={include_failed})")

    # Streaming accumulation in float64: sum, sum of squares about a shift (the first step, for stability).
    acc: dict[str, dict[str, Tensor]] = {}
    count: dict[str, int] = {}   # rows per key (steps; pixels for an image)
    n_steps = 0
    for index in indices:
        td = store.episode(index, in_memory=False)
        n_steps += td.batch_size[0]
        for key in stat_keys:
            x = _as_rows(key, td.get(key))                        # (N, D)
            if key not in acc:
                acc[key] = {"shift": x[0].clone(), "sum": torch.zeros_like(x[0]), "sq": torch.zeros_like(x[0]),
                            "min": x.min(0).values, "max": x.max(0).values}
            a = acc[key]
            d = x - a["shift"]
            a["sum"] += d.sum(0)
            a["sq"] += (d * d).sum(0)
            a["min"] = torch.minimum(a["min"], x.min(0).values)
            a["max"] = torch.maximum(a["max"], x.max(0).values)
            count[key] = count.get(key, 0) + x.shape[0]
    stats: dict[str, Tensor] = {}
    for key, a in acc.items():
        mean_d = a["sum"] / count[key]
        var = (a["sq"] / count[key] - mean_d * mean_d).clamp(min=0.0)
        stats[f"{key}.min"] = a["min"].float()
        stats[f"{key}.max"] = a["max"].float()
        stats[f"{key}.mean"] = (a["shift"] + mean_d).float()
        stats[f"{key}.std"] = var.sqrt().float()
    if save:
        save_stats(store.root, stats, metadata={"episodes": json.dumps(indices), "num_steps": str(n_steps),
                                               "keys": json.dumps(stat_keys)})
    return stats


def save_stats(root: str | os.PathLike, stats: dict[str, Tensor], metadata: dict[str, str] | None = None) -> Path:
    """Write ``stats`` to ``<root>/stats.safetensors`` atomically; returns the path."""
    for name, value in stats.items():
        if not isinstance(value, Tensor) or value.dim() != 1:
            raise ValueError(f"stats[{name!r}] must be a (D,) tensor, got {getattr(value, 'shape', value)!r}")
        if not torch.isfinite(value).all():
            raise ValueError(f"stats[{name!r}] contains NaN/inf")
    path = Path(root) / STATS_FILE
    atomic_write_bytes(path, st_save({k: v.contiguous() for k, v in stats.items()}, metadata=metadata))
    return path


def load_stats(root: str | os.PathLike, stat_keys: Sequence[str] | None = None) -> dict[str, Tensor]:
    """Read ``<root>/stats.safetensors``; with ``stat_keys``, only those keys (``KeyError`` naming a missing one)."""
    path = Path(root) / STATS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no stats at {path}; run admitdiff.data.stats.compute_stats(store) first")
    try:
        stats = st_load(path.read_bytes())
    except Exception as err:  # safetensors raises its own SafetensorError on a bad header
        raise StoreCorruptError(path, f"unreadable safetensors file ({err})") from err
    if stat_keys is None:
        return stats
    out = {}
    for key in stat_keys:
        for stat in STAT_NAMES:
            name = f"{key}.{stat}"
            if name not in stats:
                have = sorted({n.rsplit(".", 1)[0] for n in stats})
                raise KeyError(f"stats file {path} has no {name!r} (keys with stats: {have})")
            out[name] = stats[name]
    return out


def stats_problem(store: EpisodeStore) -> str | None:
    """Why ``<root>/stats.safetensors`` is not the default stats of the store as it is now, or None if it is.

    "Default" = what :func:`compute_stats` writes with its defaults: every float key and image, over the
    successful episodes. The file records its episodes and keys in its metadata; a file without them (saved by
    :func:`save_stats` alone) counts as current unless it is older than the manifest."""
    path = store.root / STATS_FILE
    if not path.is_file():
        return f"{path} is missing"
    try:
        with safe_open(str(path), framework="pt") as fh:
            meta = fh.metadata() or {}
    except Exception as err:  # safetensors raises its own SafetensorError on a bad header
        return f"{path} is unreadable ({one_line(err)})"
    if "episodes" not in meta:
        older = path.stat().st_mtime < (store.root / MANIFEST_FILE).stat().st_mtime
        return f"{path} is older than the manifest" if older else None
    if json.loads(meta["episodes"]) != store.episode_indices(True):
        return f"{path} covers other episodes than the store's {len(store.episode_indices(True))} successful ones"
    if json.loads(meta.get("keys", "null")) != _default_keys(store):
        return f"{path} covers keys {meta.get('keys')}, the store has {_default_keys(store)}"
    return None


def slice_stats(stats: dict[str, Tensor], key: str = keys.ACTION,
                slices: dict[str, slice] | None = None) -> dict[str, dict[str, Tensor]]:
    """``{slice_name: {stat: (d,)}}`` cut from the per-dimension stats of ``key`` (default the action slices)."""
    slices = keys.ACTION_SLICES if slices is None else slices
    out = {}
    for name, sl in slices.items():
        out[name] = {}
        for stat in STAT_NAMES:
            full = f"{key}.{stat}"
            if full not in stats:
                raise KeyError(f"stats have no {full!r}")
            out[name][stat] = stats[full][sl]
    return out
