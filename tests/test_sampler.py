"""WindowDataset: Diffusion Policy's SequenceSampler convention, edge padding, episode isolation, errors."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from torch.utils.data import DataLoader

from admitdiff import keys
from admitdiff.data.sampler import WindowDataset, collate_windows, window_count
from admitdiff.data.store import EpisodeStore

sys.path.insert(0, str(Path(__file__).parent))
from data_helpers import TASK, make_episode, make_meta  # noqa: E402

LENGTHS = (5, 9, 12, 7)   # episode 3 is a failed demonstration
FAILED = (3,)


@pytest.fixture()
def store(tmp_path):
    s = EpisodeStore.create(tmp_path / "s", TASK)
    for e, n in enumerate(LENGTHS):
        s.append_episode(make_episode(e, n), make_meta(e, success=e not in FAILED))
    return s


def dp_reference(n_steps: int, to: int, tp: int, ta: int) -> list[tuple[list[int], list[bool]]]:
    """Diffusion Policy's create_indices + sample_sequence for one episode, written out literally:
    sequence_length = Tp, pad_before = To - 1, pad_after = Ta - 1; padding repeats the edge sample."""
    out = []
    for idx in range(-(to - 1), n_steps - tp + (ta - 1) + 1):
        buffer_start, buffer_end = max(idx, 0), min(idx + tp, n_steps)
        sample_start = buffer_start - idx
        sample_end = tp - ((idx + tp) - buffer_end)
        sample = list(range(buffer_start, buffer_end))
        data = [sample[0]] * sample_start + sample + [sample[-1]] * (tp - sample_end)
        mask = [False] * sample_start + [True] * len(sample) + [False] * (tp - sample_end)
        out.append((data, mask))
    return out


@pytest.mark.parametrize("to,tp,ta", [(2, 16, 8), (2, 6, 3), (1, 4, 4), (3, 8, 2)])
def test_windows_match_diffusion_policy_and_never_mix_episodes(store, to, tp, ta):
    ds = WindowDataset(store, [keys.EE_POS, keys.IMAGE_GLOBAL, "pos_cmd"], obs_horizon=to, pred_horizon=tp,
                       action_horizon=ta)
    successful = [e for e in range(len(LENGTHS)) if e not in FAILED]
    expected = [(e, data, mask) for e in successful for data, mask in dp_reference(LENGTHS[e], to, tp, ta)]
    assert len(ds) == len(expected) == sum(window_count(LENGTHS[e], to, tp, ta) for e in successful)
    for i, (e, data, mask) in enumerate(expected):
        w = ds[i]
        steps = torch.tensor(data, dtype=torch.float32)
        assert int(w[keys.EPISODE]) == e
        assert w[keys.PAD_MASK].tolist() == mask
        assert w[keys.STEP].tolist() == data
        # values encode (episode, step): 100 e + t in dim 0, + 1000 d in dim d
        assert w[keys.ACTION].shape == (tp, keys.ACTION_DIM)
        assert torch.equal(w[keys.ACTION][:, 0], 100 * e + steps)
        assert torch.equal(w[keys.ACTION][:, keys.ACTION_FORCE.start], 100 * e + steps + 1000 * 25)
        assert w[keys.EE_POS].shape == (to, 3)
        assert torch.equal(w[keys.EE_POS][:, 1], 100 * e + steps[:to] + 1000)
        assert torch.equal(w["pos_cmd"][:, 0], 100 * e + steps[:to] + 0.5)
        assert w[keys.IMAGE_GLOBAL].shape == (to, 3, 4, 5) and w[keys.IMAGE_GLOBAL].dtype == torch.uint8
        assert torch.equal(w[keys.IMAGE_GLOBAL][:, 0, 0, 0].long(), (7 * e + steps[:to].long()) % 256)


def test_docstring_example_windows(tmp_path):
    s = EpisodeStore.create(tmp_path / "s", TASK)
    s.append_episode(make_episode(0, 5), make_meta(0))
    ds = WindowDataset(s, [keys.EE_POS], obs_horizon=2, pred_horizon=6, action_horizon=3)
    assert len(ds) == 3
    assert [ds[i][keys.STEP].tolist() for i in range(3)] == [[0, 0, 1, 2, 3, 4], [0, 1, 2, 3, 4, 4],
                                                          [1, 2, 3, 4, 4, 4]]
    assert [ds[i][keys.PAD_MASK].tolist() for i in range(3)] == [
        [False, True, True, True, True, True], [True] * 5 + [False], [True] * 4 + [False] * 2]
    # the window's last obs step is the current step t, and the executed actions t..t+Ta-1 sit at
    # window positions To-1 .. To+Ta-2
    for i in range(3):
        w = ds[i]
        t = i
        assert int(w[keys.EE_POS][-1, 0]) == t
        assert w[keys.STEP][1:4].tolist() == [min(t + k, 4) for k in range(3)]


def test_failed_episodes_dropped_by_default(store):
    ds = WindowDataset(store, [keys.EE_POS], obs_horizon=2, pred_horizon=6, action_horizon=3)
    assert 3 not in set(ds.get_batch(torch.arange(len(ds)))[keys.EPISODE].tolist())
    ds_all = WindowDataset(store, [keys.EE_POS], obs_horizon=2, pred_horizon=6, action_horizon=3,
                           include_failed=True)
    assert set(ds_all.get_batch(torch.arange(len(ds_all)))[keys.EPISODE].tolist()) == {0, 1, 2, 3}
    assert len(ds_all) - len(ds) == window_count(LENGTHS[3], 2, 6, 3)
    only = WindowDataset(store, [keys.EE_POS], obs_horizon=2, pred_horizon=6, action_horizon=3, episodes=[1])
    assert set(only.get_batch(torch.arange(len(only)))[keys.EPISODE].tolist()) == {1}


def test_collate_gives_batch_time_layout(store):
    ds = WindowDataset(store, [keys.EE_POS, keys.IMAGE_PALM, keys.WRENCH], obs_horizon=2, pred_horizon=8,
                       action_horizon=4)
    loader = DataLoader(ds, batch_size=5, shuffle=False, collate_fn=collate_windows)
    batch = next(iter(loader))
    assert batch.batch_size == torch.Size([5])
    assert batch[keys.EE_POS].shape == (5, 2, 3)
    assert batch[keys.IMAGE_PALM].shape == (5, 2, 3, 4, 5)
    assert batch[keys.ACTION].shape == (5, 8, keys.ACTION_DIM)
    assert batch[keys.PAD_MASK].shape == (5, 8) and batch[keys.PAD_MASK].dtype == torch.bool
    vec = ds.get_batch(torch.arange(5))
    for key in (keys.EE_POS, keys.IMAGE_PALM, keys.ACTION, keys.PAD_MASK, keys.STEP, keys.EPISODE):
        assert torch.equal(batch[key], vec[key]), key
    assert torch.equal(ds.get_batch([-1])[keys.STEP], ds[len(ds) - 1][keys.STEP][None])
    with pytest.raises(IndexError, match="out of range"):
        ds.get_batch([len(ds)])


def test_errors_name_expected_and_actual(store):
    with pytest.raises(KeyError, match="'object_pose' is not in the store"):
        WindowDataset(store, [keys.EE_POS, "object_pose"])
    with pytest.raises(ValueError, match=r"action_horizon=16 exceeds pred_horizon - obs_horizon \+ 1 = 15"):
        WindowDataset(store, [keys.EE_POS], obs_horizon=2, pred_horizon=16, action_horizon=16)
    with pytest.raises(ValueError, match="pred_horizon=1 must be >= obs_horizon=2"):
        WindowDataset(store, [keys.EE_POS], obs_horizon=2, pred_horizon=1, action_horizon=1)
    with pytest.raises(ValueError, match="obs_horizon must be a positive int, got 0"):
        WindowDataset(store, [keys.EE_POS], obs_horizon=0)
    with pytest.raises(TypeError, match="single str"):
        WindowDataset(store, keys.EE_POS)
    with pytest.raises(ValueError, match="too short.*at least 24 steps"):
        WindowDataset(store, [keys.EE_POS], obs_horizon=1, pred_horizon=24, action_horizon=1)
