"""Demonstration data: episode store (TensorDict memmap, atomic writes), training windows, normaliser stats.

Pure tensordict / torch / torchrl: nothing here imports MuJoCo or the simulator. ``data/README.md`` documents
the on-disk layout.
"""

from admitdiff.data.sampler import WindowDataset, collate_windows, replay_buffer, window_count
from admitdiff.data.stats import compute_stats, load_stats, save_stats, slice_stats
from admitdiff.data.store import EpisodeMeta, EpisodeStore, StoreCorruptError, validate_episode

__all__ = [
    "EpisodeStore", "EpisodeMeta", "StoreCorruptError", "validate_episode",
    "WindowDataset", "collate_windows", "window_count", "replay_buffer",
    "compute_stats", "load_stats", "save_stats", "slice_stats",
]
