"""Training windows over an :class:`~admitdiff.data.store.EpisodeStore`, Diffusion Policy's SequenceSampler.

Index convention (Chi et al. 2023, ``SequenceSampler`` with ``pad_before = To - 1``, ``pad_after = Ta - 1``).
A window is anchored at its *current* step ``t`` (the last observed step). It holds

    observations  steps ``t-To+1 .. t``                      (To steps)
    actions       steps ``t-To+1 .. t-To+Tp``                (Tp steps; they start at the FIRST obs step)

and the policy executes actions ``t .. t+Ta-1`` (window positions ``To-1 .. To+Ta-2``). For an episode of
``T`` steps the anchors are ``t = 0 .. T - Tp + To + Ta - 2``, i.e. ``T - Tp + To + Ta - 1`` windows per
episode. Steps outside ``[0, T-1]`` repeat the edge step (step 0 before the start, step T-1 after the end);
``keys.PAD_MASK`` (Tp,) is True where the window step is real. The obs steps are window positions ``0..To-1``,
so their mask is ``PAD_MASK[:To]``. Example, To=2, Tp=6, Ta=3, T=5 (3 windows; ``*`` marks a padded copy of
the edge step)::

    anchor t | window position 0 1 2 3 4 5 -> episode step | obs steps | PAD_MASK    | executed (pos 1..3)
    ---------+-------------------------------------------+-----------+-------------+--------------------
       0     |                 0* 0  1  2  3  4           | 0*, 0     | F T T T T T | 0 1 2
       1     |                 0  1  2  3  4  4*          | 0, 1      | T T T T T F | 1 2 3
       2     |                 1  2  3  4  4* 4*          | 1, 2      | T T T T F F | 2 3 4

Windows never cross episodes. Failed episodes are excluded unless ``include_failed=True``.
"""

from __future__ import annotations

import os
from typing import Sequence

import torch
from tensordict import TensorDict
from torch.utils.data import Dataset

from admitdiff import keys
from admitdiff.data.store import EpisodeStore

__all__ = ["WindowDataset", "collate_windows", "window_count", "replay_buffer"]


def window_count(n_steps: int, obs_horizon: int, pred_horizon: int, action_horizon: int) -> int:
    """Number of windows of an episode of ``n_steps`` steps (0 if it is too short), see the module docstring."""
    return max(0, n_steps - pred_horizon + obs_horizon + action_horizon - 1)


def collate_windows(windows: Sequence[TensorDict]) -> TensorDict:
    """Stack window TensorDicts into a batch: obs (B, To, ...), action (B, Tp, D), pad mask (B, Tp)."""
    return torch.stack(list(windows), dim=0)


class WindowDataset(Dataset):
    """Fixed-length training windows, one per anchor step of every selected episode.

    Args:
        store: the episode store.
        obs_keys: per-step observation keys to return, each shaped (To, ...).
        action_key: the label key, returned (Tp, D).
        obs_horizon: To >= 1. pred_horizon: Tp >= To. action_horizon: 1 <= Ta <= Tp - To + 1.
        include_failed: keep episodes with ``success=False`` (default False: drop them).
        episodes: explicit episode indices (e.g. a train/val split); overrides ``include_failed``.

    Each item is a TensorDict (batch size []) with the obs keys (To, ...), ``action_key`` (Tp, D),
    ``keys.PAD_MASK`` (Tp,) bool, ``keys.EPISODE`` () int64 and ``keys.STEP`` (Tp,) int64: the episode step
    each window position was read from (after edge clamping). Use :func:`collate_windows` as the
    DataLoader's ``collate_fn``, or :meth:`get_batch` for vectorised batches.

    The selected episodes are loaded into memory once (file hashes verified on that load) and concatenated;
    an index table of (episode start row, episode length, window start step) is built once.
    """

    def __init__(self, store: EpisodeStore, obs_keys: Sequence[str], action_key: str = keys.ACTION, *,
                 obs_horizon: int = 2, pred_horizon: int = 16, action_horizon: int = 8,
                 include_failed: bool = False, episodes: Sequence[int] | None = None):
        for name, value in (("obs_horizon", obs_horizon), ("pred_horizon", pred_horizon),
                            ("action_horizon", action_horizon)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if pred_horizon < obs_horizon:
            raise ValueError(f"pred_horizon={pred_horizon} must be >= obs_horizon={obs_horizon} "
                             "(the action window starts at the first obs step)")
        if action_horizon > pred_horizon - obs_horizon + 1:
            raise ValueError(f"action_horizon={action_horizon} exceeds pred_horizon - obs_horizon + 1 = "
                             f"{pred_horizon - obs_horizon + 1} (executed actions t..t+Ta-1 must lie in the "
                             "predicted window)")
        if isinstance(obs_keys, str):
            raise TypeError(f"obs_keys must be a sequence of keys, got the single str {obs_keys!r}")
        obs_keys = tuple(obs_keys)
        if not obs_keys:
            raise ValueError("obs_keys is empty; expected at least one observation key")
        if len(set(obs_keys)) != len(obs_keys) or action_key in obs_keys:
            raise ValueError(f"obs_keys {obs_keys} must be distinct and must not contain action_key {action_key!r}")
        schema = store.schema or {}
        for key in (*obs_keys, action_key):
            if key not in schema:
                raise KeyError(f"key {key!r} is not in the store at {store.root}; available: {sorted(schema)}")
        if len(schema[action_key]["shape"]) != 1:
            raise ValueError(f"action_key {action_key!r} must be (T, D) per episode, got per-step shape "
                             f"{schema[action_key]['shape']}")

        self.obs_keys = obs_keys
        self.action_key = action_key
        self.obs_horizon, self.pred_horizon, self.action_horizon = obs_horizon, pred_horizon, action_horizon
        self.episodes = list(episodes) if episodes is not None else \
            store.episode_indices(None if include_failed else True)
        if not self.episodes:
            raise ValueError(f"no episodes selected from {store.root} (store has {store.num_episodes}, "
                             f"{len(store.failed_episodes())} failed; include_failed={include_failed})")

        parts, rows = [], []   # rows: (episode id, first buffer row, length, window start step)
        offset = 0
        for index in self.episodes:
            td = store.episode(index).select(*obs_keys, action_key)
            n_steps = td.batch_size[0]
            for start in range(-(obs_horizon - 1), n_steps - pred_horizon + action_horizon):
                rows.append((index, offset, n_steps, start))
            parts.append(td)
            offset += n_steps
        if not rows:
            raise ValueError(f"episodes {self.episodes} are all too short for To={obs_horizon}, "
                             f"Tp={pred_horizon}, Ta={action_horizon}: an episode needs at least "
                             f"{pred_horizon - obs_horizon - action_horizon + 2} steps")
        self._buffer = torch.cat(parts)                          # (N, ...) all selected steps
        self._index = torch.tensor(rows, dtype=torch.int64)      # (num_windows, 4)
        self._offsets = torch.arange(pred_horizon, dtype=torch.int64)  # (Tp,)

    def __len__(self) -> int:
        return self._index.shape[0]

    def _steps(self, items: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        rows = self._index[items]                                            # (B, 4)
        raw = rows[:, 3:4] + self._offsets                                   # (B, Tp) unclamped steps
        length = rows[:, 2:3]
        steps = raw.clamp(min=0).minimum(length - 1)                         # (B, Tp) edge-repeated
        real = (raw >= 0) & (raw < length)                                   # (B, Tp)
        return rows[:, 0], rows[:, 1:2] + steps, steps, real

    def get_batch(self, items: torch.Tensor | Sequence[int]) -> TensorDict:
        """Windows ``items`` as one TensorDict of batch size [B] (same content as stacking ``self[i]``)."""
        items = torch.as_tensor(items, dtype=torch.int64).reshape(-1)
        if items.numel() and (items.min() < -len(self) or items.max() >= len(self)):
            raise IndexError(f"window index out of range [0, {len(self)}): {items.tolist()}")
        items = items % len(self)
        episode, buffer_rows, steps, real = self._steps(items)
        obs_rows = buffer_rows[:, : self.obs_horizon]                        # (B, To)
        out = {key: self._buffer.get(key)[obs_rows] for key in self.obs_keys}   # (B, To, ...)
        out[self.action_key] = self._buffer.get(self.action_key)[buffer_rows]   # (B, Tp, D)
        out[keys.PAD_MASK] = real
        out[keys.EPISODE] = episode
        out[keys.STEP] = steps
        return TensorDict(out, batch_size=[items.shape[0]])

    def __getitem__(self, item: int) -> TensorDict:
        if isinstance(item, bool) or not isinstance(item, int):
            item = int(item)
        return self.get_batch([item])[0]


def replay_buffer(store: EpisodeStore, batch_size: int, *, slice_len: int | None = None,
                  include_failed: bool = False, episodes: Sequence[int] | None = None,
                  select: Sequence[str] | None = None, scratch_dir: str | os.PathLike | None = None,
                  strict_length: bool = True):
    """A TorchRL ``TensorDictReplayBuffer`` over the store's steps (episodes contiguous, in index order).

    Every step carries ``keys.EPISODE`` and ``keys.STEP``. With ``slice_len`` the sampler is a
    ``SliceSampler(traj_key=keys.EPISODE, output_layout="batch_time")`` and ``sample()`` returns
    ``(batch_size // slice_len, slice_len)`` sub-trajectories that never cross episodes; without it, a
    uniform ``RandomSampler`` over steps, shape ``(batch_size,)``. ``scratch_dir`` selects a
    ``LazyMemmapStorage`` there (a memmap copy) instead of a ``LazyTensorStorage`` in RAM. ``select``
    restricts the stored keys (EPISODE and STEP are always kept).
    """
    # torchrl takes seconds to import; only this path needs it.
    from torchrl.data import (LazyMemmapStorage, LazyTensorStorage, RandomSampler, SliceSampler,
                              TensorDictReplayBuffer)

    indices = list(episodes) if episodes is not None else store.episode_indices(None if include_failed else True)
    if not indices:
        raise ValueError(f"no episodes to put in the replay buffer (store has {store.num_episodes}, "
                         f"include_failed={include_failed}, episodes={episodes})")
    parts = []
    for index in indices:
        td = store.episode(index)
        if select is not None:
            td = td.select(*select, keys.EPISODE, keys.STEP, strict=True)
        parts.append(td)
    steps = torch.cat(parts)   # (N,)
    n_total = steps.batch_size[0]
    storage = (LazyMemmapStorage(n_total, scratch_dir=str(scratch_dir)) if scratch_dir is not None
               else LazyTensorStorage(n_total))
    if slice_len is not None:
        if slice_len < 1 or batch_size % slice_len:
            raise ValueError(f"batch_size={batch_size} must be a positive multiple of slice_len={slice_len}")
        sampler = SliceSampler(slice_len=slice_len, traj_key=keys.EPISODE, strict_length=strict_length,
                               cache_values=True, output_layout="batch_time")
    else:
        sampler = RandomSampler()
    buffer = TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=batch_size)
    buffer.extend(steps)
    return buffer
