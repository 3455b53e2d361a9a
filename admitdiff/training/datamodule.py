"""LightningDataModule over an episode store (``admitdiff.data``): TorchRL replay buffers of training windows, a
by-episode val split, stats.

The windows come from the policy config (LeRobot's way: the data follows the policy): the obs keys are the policy's
``obs_spec()`` and To, Tp, Ta its ``obs_horizon``, ``pred_horizon``, ``action_horizon``, taken from the
LightningModule the trainer runs (``setup``; the CLI calls :meth:`WindowDataModule.use_policy` before the trainer
starts). Batches are TensorDicts of batch size [B] (``admitdiff.data.sampler``): the obs keys (B, To, ...),
``keys.ACTION`` (B, Tp, 28), ``keys.PAD_MASK`` (B, Tp), ``keys.EPISODE`` (B,), ``keys.STEP`` (B, Tp). A training
epoch is ceil(windows / (B x ranks)) batches per rank, each drawn uniformly from the training buffer, distinct windows
within a step (``torchrl.data.ReplayBufferDataset``: in the training process, or split between DataLoader workers,
each reseeded from its worker seed); the draws follow ``torch.initial_seed()`` (``seed_everything``) of rank 0: same
seed, same batches.

DDP (``training.distributed``, docs/distributed.md): every rank holds the same sampler seed, draws the step's global
batch of ranks x B windows and takes its own B (``WindowSampler.set_rank``), so the ranks' windows are disjoint in
every step and one process with batch ranks x B sees the same windows in the same order. With DataLoader workers the
same holds worker by worker: the loader's generator (the same seed on every rank) gives worker w the same worker
seed on every rank, and batch i comes from worker i mod W everywhere. Lightning adds no ``DistributedSampler`` to
the training loader (an ``IterableDataset``: ``use_distributed_sampler`` leaves it alone); the validation loader
(map-style, one item = one batch) gets Lightning's, each rank validating its share of the batches.
Validation reads every held-out window once, in order.
"""

from __future__ import annotations

import math
import multiprocessing
import random
import warnings
from typing import Sequence

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_warn
from torch.utils.data import DataLoader, Dataset
from torchrl.data import ReplayBufferDataset, tensordict_collate

from admitdiff import keys
from admitdiff.data import EpisodeStore, StoreCorruptError, load_stats
from admitdiff.data.sampler import WindowReplayBuffer, check_horizons, window_buffer
from admitdiff.data.stats import stats_problem
from admitdiff.errors import UserError
from admitdiff.models.config import PolicyConfig
from admitdiff.training import distributed

HORIZONS = ("obs_horizon", "pred_horizon", "action_horizon")
_FORK = "fork" if "fork" in multiprocessing.get_all_start_methods() else None
# an epoch's batches are split between the DataLoader workers (ReplayBufferDataset), so its len is exact
warnings.filterwarnings("ignore", message="Your `IterableDataset` has `__len__` defined")


class _Epoch(ReplayBufferDataset):
    """One training epoch of a window buffer: ``num_batches`` draws (``len`` for Lightning's schedule)."""

    def __len__(self) -> int:
        return self.num_batches


class _InOrder(Dataset):
    """Every window of a buffer once, in window order: item ``k`` is windows ``[k B, (k + 1) B)``."""

    def __init__(self, buffer: WindowReplayBuffer, batch_size: int) -> None:
        self.buffer, self.batch_size = buffer, batch_size

    def __len__(self) -> int:
        return math.ceil(self.buffer.num_windows / self.batch_size)

    def __getitem__(self, k: int):
        if not 0 <= k < len(self):
            raise IndexError(k)
        stop = min(self.buffer.num_windows, (k + 1) * self.batch_size)
        return self.buffer.windows(torch.arange(k * self.batch_size, stop))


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
    policy that observes the wrench (``obs_keys``). The CLI calls it before it starts anything (and again once the
    policy gave the obs keys); :meth:`WindowDataModule.setup` too."""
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
                        f"(zeros), but the policy observes {keys.WRENCH!r}; train a force-blind method (DP, CP) "
                        "or drop the wrench from the observations")


class WindowDataModule(L.LightningDataModule):
    """Args:
        data_root: episode store directory (with ``stats.safetensors``).
        obs_keys, obs_horizon, pred_horizon, action_horizon: None (the default): the policy's (``obs_spec()``
            keys, To, Tp, Ta). Given, they must agree with the policy's (obs_keys covering its observations,
            the horizons equal), else :meth:`use_policy` raises a one-line :class:`UserError`; without a policy
            (a DataModule used on its own) obs_keys must be given and unset horizons are ``PolicyConfig``'s
            defaults.
        batch_size, num_workers: windows per batch; DataLoader worker processes (0: load in the training process).
        val_fraction: fraction of EPISODES held out for validation (and ``test``).
        split_seed: seed of the episode shuffle of the split.
        include_failed: also train on failed demonstrations.

    After ``setup``: ``train_buffer`` / ``val_buffer`` (:class:`~admitdiff.data.sampler.WindowReplayBuffer`; the
    latter None without held-out episodes), ``train_episodes``, ``val_episodes``, ``stats``, ``task``.
    """

    def __init__(self, data_root: str, obs_keys: list[str] | None = None, action_key: str = keys.ACTION,
                 obs_horizon: int | None = None, pred_horizon: int | None = None, action_horizon: int | None = None,
                 batch_size: int = 64, num_workers: int = 0, val_fraction: float = 0.1, split_seed: int = 0,
                 include_failed: bool = False) -> None:
        super().__init__()
        if obs_keys is not None and (isinstance(obs_keys, str) or not obs_keys):
            raise ValueError(f"obs_keys must be a non-empty list of keys, got {obs_keys!r}")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        if batch_size < 1 or num_workers < 0:
            raise ValueError(f"batch_size must be >= 1 and num_workers >= 0, got {batch_size}, {num_workers}")
        self.save_hyperparameters()
        self.data_root = data_root
        self.action_key = action_key
        self._given = {"obs_keys": None if obs_keys is None else list(obs_keys), "obs_horizon": obs_horizon,
                       "pred_horizon": pred_horizon, "action_horizon": action_horizon}
        defaults = PolicyConfig.__dataclass_fields__
        self._set_windows(self._given["obs_keys"],
                          *(defaults[h].default if self._given[h] is None else self._given[h] for h in HORIZONS))
        self.batch_size, self.num_workers = batch_size, num_workers
        self.val_fraction, self.split_seed = val_fraction, split_seed
        self.include_failed = include_failed
        self.stats: dict[str, torch.Tensor] | None = None
        self.task: str | None = None
        self.train_buffer: WindowReplayBuffer | None = None
        self.val_buffer: WindowReplayBuffer | None = None
        self.train_episodes: list[int] = []
        self.val_episodes: list[int] = []

    # ---- the windows, from the policy -----------------------------------------------------------------------
    def _set_windows(self, obs_keys: list[str] | None, obs_horizon: int, pred_horizon: int,
                     action_horizon: int) -> None:
        check_horizons(obs_horizon, pred_horizon, action_horizon)
        windows = (obs_keys, obs_horizon, pred_horizon, action_horizon)
        if getattr(self, "train_buffer", None) is not None and windows != self._windows():
            self.train_buffer = self.val_buffer = None      # built for other windows: setup builds them again
        self.obs_keys = obs_keys
        self.obs_horizon, self.pred_horizon, self.action_horizon = obs_horizon, pred_horizon, action_horizon

    def _windows(self) -> tuple:
        return self.obs_keys, self.obs_horizon, self.pred_horizon, self.action_horizon

    def use_policy(self, cfg: PolicyConfig) -> None:
        """Take the obs keys and horizons from the policy's config (where this DataModule left them unset); a
        given value that disagrees with the policy is a one-line :class:`UserError` naming both."""
        need = list(cfg.obs_spec())
        given = self._given["obs_keys"]
        if given is not None:
            missing = [k for k in need if k not in given]
            if missing:
                raise UserError(f"data.obs_keys {given} lacks {missing}, which the policy reads (policy obs: "
                                f"{need}); leave data.obs_keys unset to take the policy's")
        for name in HORIZONS:
            if self._given[name] is not None and self._given[name] != getattr(cfg, name):
                raise UserError(f"data.{name}={self._given[name]} but the policy's {name}={getattr(cfg, name)}; "
                                f"leave data.{name} unset to take the policy's")
        self._set_windows(given if given is not None else need, *(getattr(cfg, h) for h in HORIZONS))

    def _attached_policy(self) -> PolicyConfig | None:
        trainer = self.trainer
        module = getattr(trainer, "lightning_module", None) if trainer is not None else None
        return getattr(module, "policy_config", None)

    # ---- Lightning hooks --------------------------------------------------------------------------------------
    def setup(self, stage: str | None = None) -> None:
        cfg = self._attached_policy()
        if cfg is not None:
            self.use_policy(cfg)
        if self.train_buffer is not None:
            return
        if self.obs_keys is None:
            raise ValueError("WindowDataModule: no obs_keys; give them, or attach a policy (trainer.fit(module, "
                             "datamodule=...) or use_policy(config)) to take its")
        store = check_data(self.data_root, self.obs_keys)
        self.task = store.task
        episodes = store.episode_indices(None if self.include_failed else True)
        if not episodes:
            raise UserError(f"data.data_root {self.data_root}: no {'' if self.include_failed else 'successful '}"
                            "episodes in this store")
        self.train_episodes, self.val_episodes = split_episodes(episodes, self.val_fraction, self.split_seed)
        kw = dict(obs_horizon=self.obs_horizon, pred_horizon=self.pred_horizon, action_horizon=self.action_horizon,
                  batch_size=self.batch_size)
        self.train_buffer = window_buffer(store, self.obs_keys, self.action_key, episodes=self.train_episodes, **kw)
        self.val_buffer = (window_buffer(store, self.obs_keys, self.action_key, episodes=self.val_episodes, **kw)
                           if self.val_episodes else None)
        self.stats = store_stats(store)

    def _loader(self, dataset, **kw) -> DataLoader:
        workers = dict(num_workers=self.num_workers)
        if self.num_workers > 0:
            # importing torchrl makes spawn the global start method; the workers only index CPU tensors and fork
            # in a fraction of the time a spawned one takes to import torch, torchrl and admitdiff again
            workers.update(persistent_workers=True, multiprocessing_context=_FORK)
        return DataLoader(dataset, batch_size=None, collate_fn=tensordict_collate, **workers, **kw)

    def train_dataloader(self) -> DataLoader:
        """An epoch of ceil(windows / (B x ranks)) batches per rank (as a DistributedSampler splits one). Every
        rank seeds its sampler and loader with rank 0's ``torch.initial_seed()`` and takes its slice of each global
        batch (module docstring), so DDP ranks draw disjoint windows of one global stream."""
        rank, ranks = distributed.rank_and_world(self.trainer)
        seed = distributed.shared_seed(self.trainer)
        buffer = self.train_buffer
        buffer.sampler.set_rank(rank, ranks)
        buffer.set_rng(torch.Generator().manual_seed(seed))
        if self.batch_size * ranks > buffer.num_windows:
            rank_zero_warn(f"the global batch ({ranks} x {self.batch_size} windows) exceeds the {buffer.num_windows} "
                           "training windows: a step repeats windows (and ranks share them); lower data.batch_size")
        n_batches = math.ceil(buffer.num_windows / (self.batch_size * ranks))
        return self._loader(_Epoch(buffer, num_batches=n_batches), generator=torch.Generator().manual_seed(seed))

    def val_dataloader(self) -> DataLoader | list:
        return self._loader(_InOrder(self.val_buffer, self.batch_size)) if self.val_buffer is not None else []

    def test_dataloader(self) -> DataLoader | list:
        return self.val_dataloader()
