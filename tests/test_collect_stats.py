"""A store is complete or says so: ``collect`` (re)writes stats.safetensors whenever it is missing or not that
of the store's current episodes, a rerun with nothing left to collect included; ``fit`` on a store without stats
refuses with the command that repairs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from safetensors import safe_open
from safetensors.torch import load as st_load

from admitdiff.data import EpisodeMeta, EpisodeStore, compute_stats
from admitdiff.data.stats import stats_problem
from admitdiff.data.store import STATS_FILE
from admitdiff.demos.collect import CollectConfig, collect
from admitdiff.errors import UserError
from admitdiff.training.datamodule import WindowDataModule
from training_helpers import LOWDIM_KEYS, make_episode, make_store


def _stats_and_meta(path: Path) -> tuple[dict, dict]:
    with safe_open(str(path), framework="pt") as fh:
        meta = fh.metadata()
    return st_load(path.read_bytes()), meta


def _same(path: Path, original: bytes, tmp_path: Path) -> None:
    """Equal tensors (bitwise) and equal metadata (episodes, steps, keys). Not equal bytes: safetensors writes
    its metadata map in a per-process hash order."""
    got, got_meta = _stats_and_meta(path)
    (tmp_path / "original.safetensors").write_bytes(original)
    want, want_meta = _stats_and_meta(tmp_path / "original.safetensors")
    assert sorted(got) == sorted(want) and len(want) > 0
    for k, v in want.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape and got[k].equal(v), k
    assert got_meta == want_meta and set(want_meta) == {"episodes", "num_steps", "keys"}


def test_rerun_with_nothing_to_collect_restores_missing_stats(tmp_path):
    root = tmp_path / "drawer"
    make_store(root, n_episodes=3)                       # whole episodes + stats, as a finished collect leaves it
    original = (root / STATS_FILE).read_bytes()
    assert stats_problem(EpisodeStore.open(root)) is None
    cfg = dict(task="drawer", episodes=3, out=str(root))
    assert "stats_recomputed" not in collect(CollectConfig(**cfg), progress=False)   # current: left alone
    (root / STATS_FILE).unlink()                         # a kill after the last episode, before the stats
    summary = collect(CollectConfig(**cfg), progress=False)
    assert summary["collected"] == 0 and "missing" in summary["stats_recomputed"]
    _same(root / STATS_FILE, original, tmp_path)


def test_stats_not_of_the_current_episodes_are_recomputed(tmp_path):
    root = tmp_path / "drawer"
    store = make_store(root, n_episodes=2)
    store.append_episode(make_episode(2, 24), EpisodeMeta(seed=2, success=True, task="drawer"))  # after the stats
    assert "other episodes" in stats_problem(EpisodeStore.open(root))
    summary = collect(CollectConfig(task="drawer", episodes=3, out=str(root)), progress=False)
    assert summary["collected"] == 0 and "other episodes" in summary["stats_recomputed"]
    want = compute_stats(EpisodeStore.open(root), save=False)
    got, meta = _stats_and_meta(root / STATS_FILE)
    assert json.loads(meta["episodes"]) == [0, 1, 2] and all(got[k].equal(v) for k, v in want.items())
    (root / STATS_FILE).write_bytes(b"\x00" * 16)       # unreadable
    assert "unreadable" in stats_problem(EpisodeStore.open(root))
    collect(CollectConfig(task="drawer", episodes=3, out=str(root)), progress=False)
    assert stats_problem(EpisodeStore.open(root)) is None


def test_fit_on_a_store_without_stats_names_the_repair(tmp_path):
    root = tmp_path / "drawer"
    make_store(root, n_episodes=3)
    (root / STATS_FILE).unlink()
    dm = WindowDataModule(str(root), LOWDIM_KEYS, batch_size=4)
    with pytest.raises(UserError) as err:
        dm.setup("fit")
    msg = str(err.value)
    assert "\n" not in msg and str(root) in msg
    command = msg[msg.index("`") + 1:msg.rindex("`")]
    assert command == f"admitdiff collect --task drawer --episodes 3 --out {root}"
    collect(CollectConfig(task="drawer", episodes=3, out=str(root)), progress=False)   # what the command runs
    dm = WindowDataModule(str(root), LOWDIM_KEYS, batch_size=4)
    dm.setup("fit")
    assert dm.stats is not None


@pytest.mark.mujoco
def test_collect_rerun_with_the_same_arguments_restores_deleted_stats(tmp_path, robot_models):
    """The real command: one scripted drawer demonstration, stats deleted, the same command again."""
    out = tmp_path / "drawer"
    cmd = [sys.executable, "-m", "admitdiff.cli", "collect", "--task", "drawer", "--episodes", "1", "--out", str(out)]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    original = (out / STATS_FILE).read_bytes()
    (out / STATS_FILE).unlink()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    summary = json.loads(again.stdout[again.stdout.index("{"):])
    assert summary["collected"] == 0 and summary["already"] == 1 and "missing" in summary["stats_recomputed"]
    _same(out / STATS_FILE, original, tmp_path)
