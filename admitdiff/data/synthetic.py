"""Synthetic demonstration episodes: smooth, deterministic trajectories with the store's keys and shapes.

For tests, tools and a first run of the training stack without a simulator. The action of step t is the
proprioception of step t+1 (pose, fingers) and the negated measured force (the force the hand should apply),
so every window's action chunk is a function of its observation window.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

from admitdiff import keys
from admitdiff.data.stats import compute_stats
from admitdiff.data.store import EpisodeMeta, EpisodeStore

#: the low-dimensional observation keys a synthetic episode carries
LOWDIM_KEYS = [keys.EE_POS, keys.EE_ROT6D, keys.FINGERS, keys.WRENCH]


def make_episode(e: int, n_steps: int, image_hw: tuple[int, int] | None = None) -> TensorDict:
    """Episode ``e`` (its phase) of ``n_steps`` steps: pose (m, rot6d), fingers (rad), wrench (N, N m) and the
    action; with ``image_hw`` also two uint8 camera streams (3, H, W) whose value encodes (episode, step)."""
    t = torch.arange(n_steps, dtype=torch.float32)[:, None] / n_steps
    ph = 0.3 * e
    pos = torch.cat([0.4 + 0.1 * torch.sin(2 * t + ph), 0.1 * torch.cos(2 * t + ph), 0.2 + 0.05 * t], dim=1)  # m
    rot = torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(n_steps, 6) + 0.01 * torch.sin(t * torch.arange(6))
    fingers = 0.5 * torch.sin(t * torch.arange(1, 17) + ph)                                                  # rad
    wrench = torch.cat([torch.sin(3 * t + ph).expand(n_steps, 3) * torch.tensor([1.0, 2.0, 5.0]),            # N
                        0.1 * torch.cos(t).expand(n_steps, 3)], dim=1)                                      # N m

    def nxt(x):
        return torch.cat([x[1:], x[-1:]])

    action = torch.cat([nxt(pos), nxt(rot), nxt(fingers), -wrench[:, :3]], dim=1)
    data = {keys.EE_POS: pos, keys.EE_ROT6D: rot, keys.FINGERS: fingers, keys.WRENCH: wrench, keys.ACTION: action}
    if image_hw is not None:
        h, w = image_hw
        for i, k in enumerate((keys.IMAGE_GLOBAL, keys.IMAGE_PALM)):
            val = (torch.arange(n_steps) * 7 + 40 * e + 100 * i) % 256
            data[k] = val.to(torch.uint8)[:, None, None, None].expand(n_steps, 3, h, w).clone()
    return TensorDict(data, batch_size=[n_steps])


def make_store(root: str | Path, task: str = "drawer", n_episodes: int = 3, n_steps: int = 24,
               image_hw: tuple[int, int] | None = None) -> EpisodeStore:
    """A new store at ``root`` with ``n_episodes`` synthetic episodes and its normalizer stats."""
    store = EpisodeStore.create(root, task)
    for e in range(n_episodes):
        store.append_episode(make_episode(e, n_steps, image_hw), EpisodeMeta(seed=e, success=True, task=task))
    compute_stats(store)
    return store
