"""WindowDataModule over TorchRL replay buffers: the windows (values and pad masks) of Diffusion Policy's
convention for the policy's obs keys and horizons, the by-episode split, seeding, DataLoader workers.

Expectations are written out here (``test_sampler.dp_reference`` and the synthetic store's value encoding of
``data_helpers``: entry [t, d] of episode e is 100 e + t + 1000 d), never computed by the code under test."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import pytest
import torch

from admitdiff import keys
from admitdiff.data import EpisodeMeta, EpisodeStore, compute_stats
from admitdiff.errors import UserError
from admitdiff.training.datamodule import WindowDataModule
from admitdiff.training.diagnostics import tiny_policy_config

sys.path.insert(0, str(Path(__file__).parent))
from data_helpers import TASK, make_episode, make_meta  # noqa: E402
from test_sampler import dp_reference  # noqa: E402

LENGTHS = (20, 24, 31, 22, 27, 25)   # episode 4 is a failed demonstration
FAILED = (4,)
POLICY_OBS = [keys.EE_POS, keys.EE_ROT6D, keys.FINGERS, keys.WRENCH]   # tiny_policy_config: low-dim, wrench


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("dm") / "drawer"
    store = EpisodeStore.create(path, TASK)
    for e, n in enumerate(LENGTHS):
        store.append_episode(make_episode(e, n), make_meta(e, success=e not in FAILED))
    compute_stats(store)
    return str(path)


def datamodule(root, cfg=None, **kw) -> WindowDataModule:
    dm = WindowDataModule(root, **{"batch_size": 8, "val_fraction": 0.35, **kw})
    dm.use_policy(cfg or tiny_policy_config(sampler="teacher"))
    dm.setup("fit")
    return dm


def expected_windows(episodes, to, tp, ta) -> list[tuple[int, list[int], list[bool]]]:
    return [(e, data, mask) for e in episodes for data, mask in dp_reference(LENGTHS[e], to, tp, ta)]


def assert_batch_is(batch, expected, to, tp) -> None:
    """A batch against reference windows: ids, pad mask and every key's values (the store's encoding)."""
    assert batch.batch_size == (len(expected),)
    for w, (e, data, mask) in zip(batch.unbind(0), expected):
        steps = torch.tensor(data, dtype=torch.float32)
        assert int(w[keys.EPISODE]) == e and w[keys.STEP].tolist() == data and w[keys.PAD_MASK].tolist() == mask
        assert torch.equal(w[keys.ACTION], 100 * e + steps[:, None] + 1000 * torch.arange(keys.ACTION_DIM))
        for key, dim in ((keys.EE_POS, 3), (keys.EE_ROT6D, 6), (keys.FINGERS, 16), (keys.WRENCH, 6)):
            assert torch.equal(w[key], 100 * e + steps[:to, None] + 1000 * torch.arange(dim)), key


def _first_batches(dm: WindowDataModule, n: int = 3):
    return list(itertools.islice(iter(dm.train_dataloader()), n))


def test_windows_and_horizons_come_from_the_policy(root):
    cfg = tiny_policy_config(sampler="teacher", obs_horizon=3, pred_horizon=8, action_horizon=4)
    dm = datamodule(root, cfg)
    assert dm.obs_keys == POLICY_OBS and (dm.obs_horizon, dm.pred_horizon, dm.action_horizon) == (3, 8, 4)
    batch = dm.train_buffer.windows(torch.arange(dm.train_buffer.num_windows))
    assert_batch_is(batch, expected_windows(dm.train_episodes, 3, 8, 4), 3, 8)
    assert set(batch.keys()) >= {*POLICY_OBS, keys.ACTION, keys.PAD_MASK, keys.EPISODE, keys.STEP}
    assert keys.IMAGE_GLOBAL not in batch.keys()                 # only what the policy observes is loaded


def test_validation_reads_every_held_out_window_once_in_order(root):
    dm = datamodule(root)
    batches = list(dm.val_dataloader())
    assert [b.batch_size[0] for b in batches[:-1]] == [8] * (len(batches) - 1)
    assert_batch_is(torch.cat(batches), expected_windows(dm.val_episodes, 2, 16, 8), 2, 16)


def test_training_batches_are_reference_windows_of_the_training_episodes(root):
    dm = datamodule(root)
    expected = {(e, tuple(d)): (e, d, m) for e, d, m in expected_windows(dm.train_episodes, 2, 16, 8)}
    loader = dm.train_dataloader()
    assert len(loader) == -(-len(expected) // 8)                 # an epoch: as many windows as the split holds
    batches = list(loader)
    assert len(batches) == len(loader)
    for batch in batches:
        ids = [(int(e), tuple(s.tolist())) for e, s in zip(batch[keys.EPISODE], batch[keys.STEP])]
        assert all(i in expected for i in ids), ids
        assert_batch_is(batch, [expected[i] for i in ids], 2, 16)


def test_split_is_disjoint_by_episode_and_drops_failed_ones(root):
    dm = datamodule(root)
    successful = [e for e in range(len(LENGTHS)) if e not in FAILED]
    assert set(dm.train_episodes).isdisjoint(dm.val_episodes)
    assert sorted(dm.train_episodes + dm.val_episodes) == successful and len(dm.val_episodes) == 2
    train_eps = {int(e) for b in dm.train_dataloader() for e in b[keys.EPISODE]}
    val_eps = {int(e) for b in dm.val_dataloader() for e in b[keys.EPISODE]}
    assert train_eps <= set(dm.train_episodes) and val_eps == set(dm.val_episodes)
    other = datamodule(root, split_seed=1)
    assert other.val_episodes != dm.val_episodes or other.train_episodes != dm.train_episodes
    with_failed = datamodule(root, include_failed=True)
    assert sorted(with_failed.train_episodes + with_failed.val_episodes) == list(range(len(LENGTHS)))


@pytest.mark.parametrize("workers", [0, 1])
def test_same_seed_same_batches_other_seed_other_batches(root, workers):
    def batches(seed):
        torch.manual_seed(seed)                                    # what seed_everything sets
        return torch.stack([b[keys.ACTION][:, :, 0] for b in _first_batches(datamodule(root, num_workers=workers))])

    first = batches(5)
    assert torch.equal(first, batches(5))
    assert not torch.equal(first, batches(6))


def test_given_windows_must_agree_with_the_policy(root):
    blind = WindowDataModule(root, [keys.EE_POS, keys.EE_ROT6D, keys.FINGERS])
    with pytest.raises(UserError, match=r"lacks \['wrench'\]"):
        blind.use_policy(tiny_policy_config(sampler="teacher"))
    other = WindowDataModule(root, pred_horizon=12)
    with pytest.raises(UserError, match="data.pred_horizon=12 but the policy.s pred_horizon=16"):
        other.use_policy(tiny_policy_config(sampler="teacher"))
    with pytest.raises(ValueError, match="no obs_keys"):
        WindowDataModule(root).setup("fit")
    superset = WindowDataModule(root, POLICY_OBS + [keys.OBJECT_STATE], batch_size=4)
    superset.use_policy(tiny_policy_config(sampler="teacher"))
    superset.setup("fit")
    assert superset.obs_keys == POLICY_OBS + [keys.OBJECT_STATE]
    assert next(iter(superset.train_dataloader()))[keys.OBJECT_STATE].shape == (4, 2, 2)


def test_a_policy_with_other_horizons_rebuilds_the_buffers(root):
    dm = WindowDataModule(root, POLICY_OBS, batch_size=8)          # on its own: PolicyConfig's default horizons
    dm.setup("fit")
    assert dm.train_buffer.windows([0])[keys.ACTION].shape == (1, 16, keys.ACTION_DIM)
    dm.use_policy(tiny_policy_config(sampler="teacher", pred_horizon=8, action_horizon=4))
    dm.setup("fit")
    assert_batch_is(dm.train_buffer.windows(torch.arange(dm.train_buffer.num_windows)),
                    expected_windows(dm.train_episodes, 2, 8, 4), 2, 8)


def _blind_store(path: Path) -> str:
    """A store imported without a wrench (``dataset import --no-force``: zeros there, and the episodes say so)."""
    store = EpisodeStore.create(path, TASK)
    for e in range(3):
        store.append_episode(make_episode(e, 24), EpisodeMeta(seed=e, success=True, task=TASK,
                                                              info={"source": {"force": "absent (zeros)"}}))
    compute_stats(store)
    return str(path)


def test_the_cli_takes_the_windows_from_the_policy_and_refuses_a_force_blind_store(tmp_path, monkeypatch):
    import yaml

    from admitdiff.training.cli import cli_main

    monkeypatch.setenv("WANDB_MODE", "offline")
    root = _blind_store(tmp_path / "blind")

    def experiment(module: str, cfg) -> str:
        path = tmp_path / f"{module}.yaml"
        path.write_text(yaml.safe_dump({
            "run_dir": str(tmp_path / module), "trainer": {"logger": False, "max_steps": 1},
            "model": {"class_path": f"admitdiff.training.modules.{module}", "init_args": {"policy": cfg.to_dict()}},
            "data": {"data_root": root, "batch_size": 4}}))              # no obs keys, no horizons: the policy's
        return str(path)

    dp = cli_main(["-c", experiment("DDPMModule", tiny_policy_config(method="dp", pred_horizon=8,
                                                                            action_horizon=4))], run=False)
    assert dp.datamodule.obs_keys == [keys.EE_POS, keys.EE_ROT6D, keys.FINGERS]        # DP observes no force
    assert (dp.datamodule.pred_horizon, dp.datamodule.action_horizon) == (8, 4)
    with pytest.raises(UserError, match="without a wrench.*the policy observes 'wrench'") as err:
        cli_main(["-c", experiment("TeacherModule", tiny_policy_config(sampler="teacher"))], run=False)
    assert "\n" not in str(err.value)
