"""Data-parallel training (Lightning DDP) as a function of the global batch: docs/distributed.md.

With ``--trainer.strategy ddp --trainer.devices N`` every rank runs the same fit on B windows of a global batch of
N x B, and a run on N ranks equals one process with batch N x B up to the float reduction order of the gradient
average, because every random choice is made for the global batch from a stream that is identical on every rank:

* windows: every rank's sampler holds the same generator (seeded from :func:`shared_seed`), draws the step's N x B
  windows without replacement and keeps its slice (``data.sampler.WindowSampler.set_rank``), so the ranks' windows
  are disjoint in every step;
* noise, noise levels, CTM times, crops: a per-step generator seeded from the shared seed and the step
  (``models.rng.mix_seed``), drawn for the global batch and sliced (``models.rng.GlobalBatchRNG``);
* the loss is a mean over the rank's B windows, so DDP's gradient average is the mean over the N x B; the optimizer
  then steps identically on every rank, and the EMA and the student's target network, updated from those
  weights after the step, stay identical too (no extra communication).

The sampler's stream depends on the world size, so a run resumes only with the world size it was started with: the
checkpoint records it (:data:`WORLD_SIZE_CKPT_KEY`) and :func:`check_world_size` refuses another one.

No Lightning import: ``trainer`` is duck-typed (``global_rank``, ``world_size``, ``strategy.broadcast``).
"""

from __future__ import annotations

from typing import Any

import torch

from admitdiff.errors import UserError

WORLD_SIZE_CKPT_KEY = "admitdiff_world_size"


def rank_and_world(trainer: Any) -> tuple[int, int]:
    """(global rank, world size) of ``trainer``; (0, 1) without one."""
    if trainer is None:
        return 0, 1
    return int(trainer.global_rank), int(trainer.world_size)


def shared_seed(trainer: Any) -> int:
    """The run's seed, the same on every rank: ``torch.initial_seed()`` (what ``seed_everything`` set) of rank 0,
    broadcast, so ranks agree even when nothing seeded them. A collective: call it on every rank."""
    seed = int(torch.initial_seed()) % 2 ** 63
    if trainer is None:
        return seed
    return int(trainer.strategy.broadcast(seed, src=0))


def check_world_size(recorded: int | None, world_size: int, source: str) -> None:
    """Refuse to resume ``source`` (a checkpoint recorded with ``recorded`` ranks; None: not recorded, accepted)
    with ``world_size`` ranks: a one-line :class:`UserError` naming both."""
    if recorded is not None and int(recorded) != int(world_size):
        raise UserError(f"{source} was trained on {int(recorded)} processes (world size) but this fit runs "
                        f"{int(world_size)}; the window sampler's stream depends on the world size, so resume it "
                        f"with {int(recorded)} (trainer.num_nodes x trainer.devices) or start a new run_dir")
