"""Training windows over an :class:`~admitdiff.data.store.EpisodeStore`, as a TorchRL replay buffer.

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

Windows never cross episodes. Failed episodes are excluded unless ``include_failed=True``. Windows are numbered
episode by episode (in the order of ``episodes``), anchors ascending.

The buffer (:func:`window_buffer`) is a TorchRL ``TensorDictReplayBuffer``: a ``LazyTensorStorage`` holding every
step of the selected episodes (loaded once, hashes verified on that load; ``scratch_dir``: a ``LazyMemmapStorage``
there instead, which ``tools/bench_train.py`` measures no faster, so training keeps the steps in RAM as before), a
:class:`WindowSampler` that draws windows uniformly (without replacement within a step's global batch) and turns them
into storage rows (B, Tp) + the pad mask, and a storage read (:class:`WindowStorage`) that gathers the obs keys at the
first To rows of each window only and the action at all Tp (a plain TorchRL read gathers every key at every
row: with images, 8x the bytes at To=2, Tp=16). ``buffer.sample()`` is one batch TensorDict of batch size [B]:
the obs keys (B, To, ...), the action (B, Tp, D), ``keys.PAD_MASK`` (B, Tp), ``keys.EPISODE`` (B,),
``keys.STEP`` (B, Tp) (the episode step each window position was read from, after edge clamping) and TorchRL's
``"index"`` (B, Tp) (the storage rows). The sampler keeps no state between draws, so
``torchrl.data.ReplayBufferDataset`` streams it from DataLoader workers (each reseeded from the worker seed).

Data-parallel training (docs/distributed.md): every rank holds the same generator and calls
``sampler.set_rank(rank, world_size)``; each ``sample()`` then draws ONE global batch of world_size x B windows,
distinct within the step, and returns slice ``[rank B, (rank + 1) B)`` of it. The ranks' windows are disjoint in
every step, and one process with batch world_size x B draws the same windows in the same order.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import Sampler

from admitdiff import keys
from admitdiff.data.store import EpisodeStore

__all__ = ["WindowSampler", "WindowStorage", "WindowMemmapStorage", "WindowReplayBuffer", "window_buffer",
           "window_count", "check_horizons"]


def window_count(n_steps: int, obs_horizon: int, pred_horizon: int, action_horizon: int) -> int:
    """Number of windows of an episode of ``n_steps`` steps (0 if it is too short), see the module docstring."""
    return max(0, n_steps - pred_horizon + obs_horizon + action_horizon - 1)


def check_horizons(obs_horizon: int, pred_horizon: int, action_horizon: int) -> None:
    """To >= 1, Tp >= To, 1 <= Ta <= Tp - To + 1, or a ValueError naming the one that is not."""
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


class WindowSampler(Sampler):
    """Draws training windows uniformly over episodes stored back to back: each step's global batch of
    world_size x B windows without replacement (a uniform random subset in random order, ``torch.randperm``),
    this rank's B of them returned (:meth:`set_rank`; one process: rank 0 of 1, the whole batch).

    Args:
        lengths: the length of each stored episode, in storage order (episode ``i`` occupies the rows after
            those of episodes ``0..i-1``).
        obs_horizon, pred_horizon, action_horizon: To, Tp, Ta (see the module docstring).

    ``sample(storage, B)`` returns the storage rows (B, Tp) of B windows (edge steps repeated) and the info
    ``{keys.PAD_MASK: (B, Tp)}``; draws use the buffer's generator (``ReplayBuffer(generator=...)``). The
    row and mask tables of every window are built once (``num_windows`` x Tp).

    Without replacement so that DDP ranks never train on the same window in a step (with replacement they would,
    and the union would not be what one process of the global batch draws). A global batch larger than the
    windows (a tiny store) takes consecutive permutations: every window at most ceil(world_size B / windows)
    times per step, the ranks then sharing windows (``WindowDataModule`` warns). One permutation per step costs
    O(windows): ~0.1 ms for 10^4 windows.
    """

    requires_shared_state = False    # draws depend on the generator only: DataLoader workers may copy it

    def __init__(self, lengths: Sequence[int], *, obs_horizon: int, pred_horizon: int, action_horizon: int):
        check_horizons(obs_horizon, pred_horizon, action_horizon)
        self.obs_horizon, self.pred_horizon, self.action_horizon = obs_horizon, pred_horizon, action_horizon
        offsets = torch.arange(pred_horizon, dtype=torch.int64)
        rows, real, first = [], [], 0
        for n_steps in lengths:
            first_start = -(obs_horizon - 1)
            starts = torch.arange(first_start, max(first_start, n_steps - pred_horizon + action_horizon))
            raw = starts[:, None] + offsets                                  # (windows, Tp) unclamped steps
            rows.append(first + raw.clamp(0, n_steps - 1))
            real.append((raw >= 0) & (raw < n_steps))
            first += int(n_steps)
        self._rows = torch.cat(rows) if rows else torch.zeros(0, pred_horizon, dtype=torch.int64)
        self._real = torch.cat(real) if real else torch.zeros(0, pred_horizon, dtype=torch.bool)
        self.rank, self.world_size = 0, 1

    def set_rank(self, rank: int, world_size: int) -> None:
        """Draw for ``world_size`` ranks and return rank ``rank``'s slice of every global batch."""
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"need 0 <= rank < world_size, got rank {rank}, world_size {world_size}")
        self.rank, self.world_size = int(rank), int(world_size)

    @property
    def num_windows(self) -> int:
        return self._rows.shape[0]

    def window_rows(self, windows: torch.Tensor | Sequence[int]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Storage rows (B, Tp) and ``{keys.PAD_MASK: (B, Tp)}`` of windows ``windows`` (negative: from the end)."""
        windows = torch.as_tensor(windows, dtype=torch.int64).reshape(-1)
        n = self.num_windows
        if windows.numel() and (windows.min() < -n or windows.max() >= n):
            raise IndexError(f"window index out of range [0, {n}): {windows.tolist()}")
        return self._take(windows % max(n, 1))

    def _take(self, windows: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        return self._rows.index_select(0, windows), {keys.PAD_MASK: self._real.index_select(0, windows)}

    def global_batch(self, size: int) -> torch.Tensor:
        """``size`` window numbers (size,), distinct while ``size <= num_windows`` (then consecutive
        permutations), from the buffer's generator: the step's global batch."""
        if self.num_windows == 0:
            raise RuntimeError("WindowSampler has no window to sample")
        perms = [torch.randperm(self.num_windows, generator=self._rng) for _ in range(-(-size // self.num_windows))]
        return torch.cat(perms)[:size]

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        windows = self.global_batch(batch_size * self.world_size)
        return self._take(windows[self.rank * batch_size:(self.rank + 1) * batch_size])

    def _sampleable_count(self, storage, batch_size: int) -> int:
        return self.num_windows

    # the sampler holds no state beyond its tables (rebuilt from the store): nothing to save or restore
    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        return None

    def _empty(self) -> None:
        return None

    def dumps(self, path) -> None:
        return None

    def loads(self, path) -> None:
        return None

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(num_windows={self.num_windows}, obs_horizon={self.obs_horizon}, "
                f"pred_horizon={self.pred_horizon}, action_horizon={self.action_horizon}, rank={self.rank}, "
                f"world_size={self.world_size})")


class _WindowReads:
    """``get(rows)`` with window rows (B, Tp) from :class:`WindowSampler`: one TensorDict of batch size [B], the obs
    keys read at the first To rows of each window only, the action and ``keys.STEP`` at all Tp, ``keys.EPISODE``
    once per window. Any other index (an int, a slice, 1-D rows) reads steps as the TorchRL storage does."""

    def _set_window(self, obs_keys: Sequence[str], obs_horizon: int, action_key: str) -> None:
        self.obs_keys, self.obs_horizon, self.action_key = tuple(obs_keys), int(obs_horizon), action_key

    def get(self, index):
        if not (isinstance(index, torch.Tensor) and index.ndim == 2):
            return super().get(index)
        steps = self._storage     # the sampler's rows lie within the steps written (its tables were built from them)
        b, tp = index.shape
        rows, obs_rows = index.reshape(-1), index[:, : self.obs_horizon].reshape(-1)

        def take(key: str, at: torch.Tensor, n: int) -> torch.Tensor:   # index_select: ~2x a fancy index here
            values = steps.get(key).index_select(0, at)
            return values.view(b, n, *values.shape[1:])

        out = {key: take(key, obs_rows, self.obs_horizon) for key in self.obs_keys}   # (B, To, ...)
        out[self.action_key] = take(self.action_key, rows, tp)                      # (B, Tp, D)
        out[keys.STEP] = take(keys.STEP, rows, tp)                                  # (B, Tp)
        out[keys.EPISODE] = steps.get(keys.EPISODE).index_select(0, index[:, 0])    # (B,)
        return TensorDict(out, batch_size=[b])


class WindowStorage(_WindowReads, LazyTensorStorage):
    """A ``LazyTensorStorage`` of episode steps read as training windows (see :class:`_WindowReads`)."""

    def __init__(self, max_size: int, *, obs_keys: Sequence[str], obs_horizon: int, action_key: str = keys.ACTION,
                 **kwargs: Any) -> None:
        super().__init__(max_size, **kwargs)
        self._set_window(obs_keys, obs_horizon, action_key)


class WindowMemmapStorage(_WindowReads, LazyMemmapStorage):
    """A ``LazyMemmapStorage`` of episode steps read as training windows (see :class:`_WindowReads`)."""

    def __init__(self, max_size: int, *, obs_keys: Sequence[str], obs_horizon: int, action_key: str = keys.ACTION,
                 **kwargs: Any) -> None:
        super().__init__(max_size, **kwargs)
        self._set_window(obs_keys, obs_horizon, action_key)


class WindowReplayBuffer(TensorDictReplayBuffer):
    """A ``TensorDictReplayBuffer`` over a :class:`WindowStorage` and a :class:`WindowSampler` (made by
    :func:`window_buffer`). ``sample()`` draws ``batch_size`` windows; :meth:`windows` reads given ones."""

    @property
    def num_windows(self) -> int:
        return self.sampler.num_windows

    def windows(self, windows: torch.Tensor | Sequence[int]) -> TensorDict:
        """Windows ``windows`` (window numbers, see the module docstring) as one batch, the keys of ``sample()``."""
        rows, info = self.sampler.window_rows(windows)
        batch = self.storage.get(rows)
        batch.update(info)
        batch.set("index", rows)
        return batch


def _check_keys(store: EpisodeStore, obs_keys: Sequence[str], action_key: str) -> tuple[str, ...]:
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
    return obs_keys


def window_buffer(store: EpisodeStore, obs_keys: Sequence[str], action_key: str = keys.ACTION, *,
                  obs_horizon: int, pred_horizon: int, action_horizon: int, batch_size: int,
                  episodes: Sequence[int] | None = None, include_failed: bool = False,
                  generator: torch.Generator | None = None,
                  scratch_dir: str | os.PathLike | None = None) -> WindowReplayBuffer:
    """The training windows of ``episodes`` (default: the successful ones, all with ``include_failed``) as a
    :class:`WindowReplayBuffer` drawing ``batch_size`` windows per ``sample()`` (see the module docstring).

    The episodes' ``obs_keys``, ``action_key``, ``keys.EPISODE`` and ``keys.STEP`` are loaded once into a
    ``LazyTensorStorage`` (``scratch_dir``: a ``LazyMemmapStorage`` there). Raises ValueError / KeyError /
    TypeError naming a bad horizon, a key the store lacks, no episode or only episodes too short for a window.
    """
    check_horizons(obs_horizon, pred_horizon, action_horizon)
    obs_keys = _check_keys(store, obs_keys, action_key)
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    episodes = list(episodes) if episodes is not None else store.episode_indices(None if include_failed else True)
    if not episodes:
        raise ValueError(f"no episodes selected from {store.root} (store has {store.num_episodes}, "
                         f"{len(store.failed_episodes())} failed; include_failed={include_failed})")
    parts = [store.episode(i).select(*obs_keys, action_key, keys.EPISODE, keys.STEP) for i in episodes]
    sampler = WindowSampler([p.batch_size[0] for p in parts], obs_horizon=obs_horizon, pred_horizon=pred_horizon,
                            action_horizon=action_horizon)
    if sampler.num_windows == 0:
        raise ValueError(f"episodes {episodes} are all too short for To={obs_horizon}, Tp={pred_horizon}, "
                         f"Ta={action_horizon}: an episode needs at least "
                         f"{pred_horizon - obs_horizon - action_horizon + 2} steps")
    steps = torch.cat(parts)
    kw = dict(obs_keys=obs_keys, obs_horizon=obs_horizon, action_key=action_key)
    storage = (WindowMemmapStorage(len(steps), scratch_dir=str(scratch_dir), **kw) if scratch_dir is not None
               else WindowStorage(len(steps), **kw))
    buffer = WindowReplayBuffer(storage=storage, sampler=sampler, batch_size=batch_size, generator=generator)
    buffer.extend(steps)
    return buffer
