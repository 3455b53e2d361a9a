"""Demonstration data: episode store (TensorDict memmap, atomic writes), training windows, normaliser stats.

Pure tensordict / torch / torchrl: nothing here imports MuJoCo or the simulator. ``data/README.md`` documents
the on-disk layout. The training windows (``data.sampler``, TorchRL replay buffers) are imported on first use:
torchrl takes seconds to import and only training needs it.
"""

import importlib

from admitdiff.data.stats import compute_stats, load_stats, save_stats, slice_stats
from admitdiff.data.store import EpisodeMeta, EpisodeStore, StoreCorruptError, validate_episode

__all__ = [
    "EpisodeStore", "EpisodeMeta", "StoreCorruptError", "validate_episode",
    "WindowSampler", "WindowReplayBuffer", "window_buffer", "window_count",
    "compute_stats", "load_stats", "save_stats", "slice_stats",
]

_SAMPLER = ("WindowSampler", "WindowReplayBuffer", "window_buffer", "window_count")


def __getattr__(name: str):
    if name in _SAMPLER:
        return getattr(importlib.import_module("admitdiff.data.sampler"), name)
    raise AttributeError(f"module 'admitdiff.data' has no attribute {name!r}")
