"""The window replay buffer (``data.sampler``): Diffusion Policy's SequenceSampler convention, edge padding,
episode isolation, TorchRL sampling (seeded generator, in-RAM and memmap storage), errors.

Expectations come from ``dp_reference`` (Diffusion Policy's create_indices + sample_sequence written out) and from
the synthetic store's value encoding (``data_helpers``: entry [t, d] of episode e is 100 e + t + 1000 d), never
from the code under test."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from admitdiff import keys
from admitdiff.data.sampler import WindowSampler, window_buffer, window_count
from admitdiff.data.store import EpisodeStore

sys.path.insert(0, str(Path(__file__).parent))
from data_helpers import TASK, make_episode, make_meta  # noqa: E402

LENGTHS = (5, 9, 12, 7)   # episode 3 is a failed demonstration
FAILED = (3,)
OBS = [keys.EE_POS, keys.IMAGE_GLOBAL, "pos_cmd"]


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


def reference_windows(episodes, to, tp, ta) -> list[tuple[int, list[int], list[bool]]]:
    return [(e, data, mask) for e in episodes for data, mask in dp_reference(LENGTHS[e], to, tp, ta)]


def assert_window(w, e: int, data: list[int], mask: list[bool], to: int, tp: int) -> None:
    """One window (batch size []) against the reference: ids, mask and the values the store encodes."""
    steps = torch.tensor(data, dtype=torch.float32)
    assert int(w[keys.EPISODE]) == e
    assert w[keys.PAD_MASK].tolist() == mask
    assert w[keys.STEP].tolist() == data
    assert w[keys.ACTION].shape == (tp, keys.ACTION_DIM)
    assert torch.equal(w[keys.ACTION][:, 0], 100 * e + steps)
    assert torch.equal(w[keys.ACTION][:, keys.ACTION_FORCE.start], 100 * e + steps + 1000 * 25)
    assert w[keys.EE_POS].shape == (to, 3)
    assert torch.equal(w[keys.EE_POS][:, 1], 100 * e + steps[:to] + 1000)
    assert torch.equal(w["pos_cmd"][:, 0], 100 * e + steps[:to] + 0.5)
    assert w[keys.IMAGE_GLOBAL].shape == (to, 3, 4, 5) and w[keys.IMAGE_GLOBAL].dtype == torch.uint8
    assert torch.equal(w[keys.IMAGE_GLOBAL][:, 0, 0, 0].long(), (7 * e + steps[:to].long()) % 256)


def buffer(store, to=2, tp=6, ta=3, batch_size=8, **kw):
    return window_buffer(store, OBS, obs_horizon=to, pred_horizon=tp, action_horizon=ta, batch_size=batch_size, **kw)


@pytest.mark.parametrize("to,tp,ta", [(2, 16, 8), (2, 6, 3), (1, 4, 4), (3, 8, 2)])
def test_windows_match_diffusion_policy_and_never_mix_episodes(store, to, tp, ta):
    rb = buffer(store, to, tp, ta)
    successful = [e for e in range(len(LENGTHS)) if e not in FAILED]
    expected = reference_windows(successful, to, tp, ta)
    assert rb.num_windows == len(expected) == sum(window_count(LENGTHS[e], to, tp, ta) for e in successful)
    batch = rb.windows(torch.arange(rb.num_windows))
    assert batch.batch_size == (len(expected),)
    for i, (e, data, mask) in enumerate(expected):
        assert_window(batch[i], e, data, mask, to, tp)


def test_docstring_example_windows(tmp_path):
    s = EpisodeStore.create(tmp_path / "s", TASK)
    s.append_episode(make_episode(0, 5), make_meta(0))
    rb = window_buffer(s, [keys.EE_POS], obs_horizon=2, pred_horizon=6, action_horizon=3, batch_size=2)
    w = rb.windows([0, 1, 2])
    assert rb.num_windows == 3
    assert w[keys.STEP].tolist() == [[0, 0, 1, 2, 3, 4], [0, 1, 2, 3, 4, 4], [1, 2, 3, 4, 4, 4]]
    assert w[keys.PAD_MASK].tolist() == [[False, True, True, True, True, True], [True] * 5 + [False],
                                         [True] * 4 + [False] * 2]
    # the window's last obs step is the current step t, and the executed actions t..t+Ta-1 sit at
    # window positions To-1 .. To+Ta-2
    for t in range(3):
        assert int(w[keys.EE_POS][t, -1, 0]) == t
        assert w[keys.STEP][t, 1:4].tolist() == [min(t + k, 4) for k in range(3)]


def test_sampled_batches_are_reference_windows_and_cover_them_all(store):
    to, tp, ta = 2, 6, 3
    rb = buffer(store, to, tp, ta, batch_size=16, generator=torch.Generator().manual_seed(0))
    expected = {(e, tuple(data)): mask for e, data, mask in reference_windows((0, 1, 2), to, tp, ta)}
    seen = set()
    for _ in range(40):
        batch = rb.sample()
        assert batch.batch_size == (16,)
        assert batch[keys.EE_POS].shape == (16, to, 3) and batch[keys.IMAGE_GLOBAL].shape == (16, to, 3, 4, 5)
        assert batch[keys.ACTION].shape == (16, tp, keys.ACTION_DIM) and batch[keys.PAD_MASK].dtype == torch.bool
        for w in batch.unbind(0):
            key = (int(w[keys.EPISODE]), tuple(w[keys.STEP].tolist()))
            assert key in expected, key
            assert_window(w, key[0], list(key[1]), expected[key], to, tp)
            seen.add(key)
    assert seen == set(expected)   # 640 uniform draws over 18 windows reach every one


def test_the_buffer_generator_decides_the_draws(store):
    def draws(seed):
        rb = buffer(store, batch_size=12, generator=torch.Generator().manual_seed(seed))
        return torch.stack([rb.sample()[keys.ACTION][:, :, 0] for _ in range(3)])

    assert torch.equal(draws(1), draws(1))
    assert not torch.equal(draws(1), draws(2))


def test_failed_episodes_dropped_by_default(store):
    rb = buffer(store)
    assert 3 not in set(rb.windows(torch.arange(rb.num_windows))[keys.EPISODE].tolist())
    rb_all = buffer(store, include_failed=True)
    assert set(rb_all.windows(torch.arange(rb_all.num_windows))[keys.EPISODE].tolist()) == {0, 1, 2, 3}
    assert rb_all.num_windows - rb.num_windows == window_count(LENGTHS[3], 2, 6, 3)
    only = buffer(store, episodes=[1])
    assert set(only.windows(torch.arange(only.num_windows))[keys.EPISODE].tolist()) == {1}
    assert len(only) == LENGTHS[1]     # the storage holds steps; the sampler numbers windows


def test_memmap_storage_reads_the_same_windows(store, tmp_path):
    ram, mm = buffer(store), buffer(store, scratch_dir=tmp_path / "rb")
    assert any((tmp_path / "rb").rglob("*.memmap"))
    ids = torch.arange(ram.num_windows)
    a, b = ram.windows(ids), mm.windows(ids)
    for key in (*OBS, keys.ACTION, keys.PAD_MASK, keys.STEP, keys.EPISODE):
        assert torch.equal(a[key], b[key]), key


def test_plain_storage_reads_and_bad_indices(store):
    rb = buffer(store)
    first = rb.storage.get(torch.arange(3))          # 1-D rows: steps, as any TorchRL storage
    assert first.batch_size == (3,) and first[keys.STEP].tolist() == [0, 1, 2]
    assert torch.equal(rb.windows([-1])[keys.STEP], rb.windows([rb.num_windows - 1])[keys.STEP])
    with pytest.raises(IndexError, match="out of range"):
        rb.windows([rb.num_windows])
    assert WindowSampler([3], obs_horizon=1, pred_horizon=8, action_horizon=1).num_windows == 0


def test_errors_name_expected_and_actual(store):
    def make(obs=(keys.EE_POS,), **kw):
        args = dict(obs_horizon=2, pred_horizon=16, action_horizon=8, batch_size=4)
        args.update(kw)
        return window_buffer(store, obs, **args)

    with pytest.raises(KeyError, match="'object_pose' is not in the store"):
        make([keys.EE_POS, "object_pose"])
    with pytest.raises(ValueError, match=r"action_horizon=16 exceeds pred_horizon - obs_horizon \+ 1 = 15"):
        make(action_horizon=16)
    with pytest.raises(ValueError, match="pred_horizon=1 must be >= obs_horizon=2"):
        make(pred_horizon=1, action_horizon=1)
    with pytest.raises(ValueError, match="obs_horizon must be a positive int, got 0"):
        make(obs_horizon=0)
    with pytest.raises(TypeError, match="single str"):
        make(keys.EE_POS)
    with pytest.raises(ValueError, match="too short.*at least 24 steps"):
        make(obs_horizon=1, pred_horizon=24, action_horizon=1)
    with pytest.raises(ValueError, match="no episodes selected"):
        make(episodes=[])
