"""LightningDataModule over an episode store (``admitdiff.data``): windows, a by-episode val split, stats.

Batches are TensorDicts of batch size [B] with the obs keys (B, To, ...), ``keys.ACTION`` (B, Tp, 28),
``keys.PAD_MASK`` (B, Tp), built in one vectorized gather per batch (``WindowDataset.get_batch``).
"""

from __future__ import annotations

import random
from typing import Sequence

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_warn
from torch.utils.data import BatchSampler, DataLoader, Dataset, RandomSampler, SequentialSampler

from admitdiff import keys
from admitdiff.data import EpisodeStore, StoreCorruptError, WindowDataset, load_stats
from admitdiff.data.stats import stats_problem
from admitdiff.errors import UserError


class _BatchView(Dataset):
    """Indexable by a LIST of window indices (what a BatchSampler yields) -> one batch TensorDict."""

    def __init__(self, windows: WindowDataset) -> None:
        self.windows = windows

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, items: Sequence[int]):
        return self.windows.get_batch(list(items))


def _already_batched(batch):
    return batch


def split_episodes(episodes: Sequence[int], val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Shuffle episode ids with ``seed`` and hold out round(val_fraction * n) of them (at least 1 when
    val_fraction > 0 and there are >= 2 episodes). Windows never straddle the split."""
    eps = list(episodes)
    random.Random(seed).shuffle(eps)
    n_val = 0
    if val_fraction > 0 and len(eps) >= 2:
        n_val = min(len(eps) - 1, max(1, round(val_fraction * len(eps))))
    return sorted(eps[n_val:]), sorted(eps[:n_val])


def repair_command(store: EpisodeStore) -> str:
    """The command that (re)writes a store's stats: a collect with nothing left to collect computes them."""
    return f"admitdiff collect --task {store.task} --episodes {store.num_episodes} --out {store.root}"


def store_stats(store: EpisodeStore) -> dict[str, torch.Tensor]:
    """The store's normalizer stats. Missing or unreadable: a one-line :class:`UserError` naming the store and
    the command that repairs it; not those of the store's current episodes: a warning naming it."""
    problem = stats_problem(store)
    try:
        stats = load_stats(store.root)
    except (FileNotFoundError, StoreCorruptError):
        raise UserError(f"the demonstration store {store.root} has no usable stats ({problem}): "
                        f"repair it with `{repair_command(store)}`") from None
    if problem is not None:
        rank_zero_warn(f"{problem}; training with them anyway (`{repair_command(store)}` recomputes them)")
    return stats


def check_data(root: str, obs_keys: Sequence[str] = ()) -> EpisodeStore:
    """The store at ``root``, or a one-line :class:`UserError`: no store there, or a force-blind store for a
    policy that observes the wrench. The CLI calls it before it starts anything; :meth:`WindowDataModule.setup`
    too."""
    if not EpisodeStore.exists(root):
        raise UserError(f"data.data_root {root}: no demonstration store there (no manifest.json); collect one with "
                        f"`admitdiff collect --task <task> --out {root}` or import one with `admitdiff dataset import`")
    store = EpisodeStore.open(root)
    if keys.WRENCH in obs_keys:
        _refuse_force_blind(store, store.episode_indices())
    return store


def _refuse_force_blind(store: EpisodeStore, episodes: list[int]) -> None:
    """A store imported without a wrench (``admitdiff dataset import --no-force``) holds zeros there: a policy
    that observes the wrench must not train on it."""
    blind = [i for i in episodes
             if str(store.episode_meta(i).get("info", {}).get("source", {}).get("force", "")).startswith("absent")]
    if blind:
        raise UserError(f"data.data_root {store.root}: {len(blind)} episodes were imported without a wrench "
                        f"(zeros), but data.obs_keys asks for {keys.WRENCH!r}; train a force-blind method (DP, CP) "
                        "or drop the wrench from the observations")


class WindowDataModule(L.LightningDataModule):
    """Args:
        data_root: episode store directory (with ``stats.safetensors``).
        obs_keys: per-step observation keys to load (images and low-dim); must cover the policy's.
        obs_horizon, pred_horizon, action_horizon: To, Tp, Ta (must equal the policy's).
        batch_size, num_workers: DataLoader settings (num_workers=0: load in the training process).
        val_fraction: fraction of EPISODES held out for validation (and ``test``).
        split_seed: seed of the episode shuffle of the split.
        include_failed: also train on failed demonstrations.
    """

    def __init__(self, data_root: str, obs_keys: list[str], action_key: str = keys.ACTION, obs_horizon: int = 2,
                 pred_horizon: int = 16, action_horizon: int = 8, batch_size: int = 64, num_workers: int = 0,
                 val_fraction: float = 0.1, split_seed: int = 0, include_failed: bool = False,
                 drop_last: bool = False) -> None:
        super().__init__()
        if isinstance(obs_keys, str) or not obs_keys:
            raise ValueError(f"obs_keys must be a non-empty list of keys, got {obs_keys!r}")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        if batch_size < 1 or num_workers < 0:
            raise ValueError(f"batch_size must be >= 1 and num_workers >= 0, got {batch_size}, {num_workers}")
        self.save_hyperparameters()
        self.data_root = data_root
        self.obs_keys = list(obs_keys)
        self.action_key = action_key
        self.obs_horizon, self.pred_horizon, self.action_horizon = obs_horizon, pred_horizon, action_horizon
        self.batch_size, self.num_workers = batch_size, num_workers
        self.val_fraction, self.split_seed = val_fraction, split_seed
        self.include_failed, self.drop_last = include_failed, drop_last
        self.stats: dict[str, torch.Tensor] | None = None
        self.task: str | None = None
        self.train_set: WindowDataset | None = None
        self.val_set: WindowDataset | None = None
        self.train_episodes: list[int] = []
        self.val_episodes: list[int] = []

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is not None:
            return
        store = check_data(self.data_root, self.obs_keys)
        self.task = store.task
        episodes = store.episode_indices(None if self.include_failed else True)
        if not episodes:
            raise UserError(f"data.data_root {self.data_root}: no {'' if self.include_failed else 'successful '}"
                            "episodes in this store")
        self.train_episodes, self.val_episodes = split_episodes(episodes, self.val_fraction, self.split_seed)
        kw = dict(obs_horizon=self.obs_horizon, pred_horizon=self.pred_horizon, action_horizon=self.action_horizon)
        self.train_set = WindowDataset(store, self.obs_keys, self.action_key, episodes=self.train_episodes, **kw)
        self.val_set = (WindowDataset(store, self.obs_keys, self.action_key, episodes=self.val_episodes, **kw)
                        if self.val_episodes else None)
        self.stats = store_stats(store)

    def _loader(self, windows: WindowDataset, shuffle: bool) -> DataLoader:
        index = range(len(windows))
        sampler = RandomSampler(index) if shuffle else SequentialSampler(index)
        batches = BatchSampler(sampler, self.batch_size, drop_last=self.drop_last and shuffle)
        return DataLoader(_BatchView(windows), batch_size=None, sampler=batches, collate_fn=_already_batched,
                          num_workers=self.num_workers,
                          persistent_workers=self.num_workers > 0)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, shuffle=True)

    def val_dataloader(self) -> DataLoader | list:
        return self._loader(self.val_set, shuffle=False) if self.val_set is not None else []

    def test_dataloader(self) -> DataLoader | list:
        return self.val_dataloader()
