"""Tiny synthetic episodes for the data tests: every value encodes (episode, step) so windows are checkable.

Float entry ``[t, d]`` of episode ``e`` is ``100 * e + t + 1000 * d`` (integers, exact in float32), so
``value % 1000`` gives ``100 e + t``; images hold ``(7 e + t) % 256`` everywhere.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from admitdiff import keys
from admitdiff.data.store import REQUIRED_KEYS, EpisodeMeta

TASK = "drawer"


def encoded(episode: int, n_steps: int, dim: int) -> torch.Tensor:
    """(T, dim) float32 with entry [t, d] = 100 e + t + 1000 d."""
    t = torch.arange(n_steps, dtype=torch.float32)[:, None]
    d = torch.arange(dim, dtype=torch.float32)[None, :]
    return 100.0 * episode + t + 1000.0 * d


def make_episode(episode: int, n_steps: int, *, images: bool = True, extras: bool = True,
                 image_hw: tuple[int, int] = (4, 5)) -> TensorDict:
    data = {key: encoded(episode, n_steps, trailing[0]) for key, trailing in REQUIRED_KEYS.items()}
    if images:
        h, w = image_hw
        val = torch.arange(n_steps, dtype=torch.int64) + 7 * episode
        data[keys.IMAGE_GLOBAL] = (val % 256).to(torch.uint8)[:, None, None, None].expand(n_steps, 3, h, w).clone()
        data[keys.IMAGE_PALM] = ((val + 1) % 256).to(torch.uint8)[:, None, None, None].expand(n_steps, 3, h, w).clone()
    if extras:
        data["pos_cmd"] = encoded(episode, n_steps, 3) + 0.5          # demonstrator's commanded p_d
        data["gains"] = torch.tensor([[1.0, 20.0, 300.0]]).expand(n_steps, 3).clone()  # M, B, K
        data["extra"] = TensorDict({"contact": torch.arange(n_steps) % 2 == 0,
                                    "count": torch.arange(n_steps, dtype=torch.int64) * episode},
                                   batch_size=[n_steps])
    data[keys.OBJECT_STATE] = encoded(episode, n_steps, 2)
    return TensorDict(data, batch_size=[n_steps])


def make_meta(seed: int, success: bool = True) -> EpisodeMeta:
    return EpisodeMeta(seed=seed, success=success, task=TASK,
                       params={"board_height_m": 0.01 * seed, "friction": 0.8},
                       info={"demonstrator": "scripted", "note": f"seed {seed}", "gains": [1, 20, 300]})


def assert_td_equal(actual, expected) -> None:
    """Same leaf keys, dtypes, shapes and values (bitwise)."""
    a_keys = set(actual.keys(include_nested=True, leaves_only=True))
    e_keys = set(expected.keys(include_nested=True, leaves_only=True))
    assert a_keys == e_keys, f"keys differ: {a_keys ^ e_keys}"
    for key in e_keys:
        a, e = actual.get(key), expected.get(key)
        assert a.dtype == e.dtype, f"{key}: dtype {a.dtype} != {e.dtype}"
        assert a.shape == e.shape, f"{key}: shape {tuple(a.shape)} != {tuple(e.shape)}"
        assert torch.equal(torch.as_tensor(a), torch.as_tensor(e)), f"{key}: values differ"
