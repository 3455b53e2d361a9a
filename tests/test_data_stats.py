"""Normalisation stats: values against a direct computation, safetensors format, key errors."""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

import pytest
import torch
from safetensors import safe_open

from admitdiff import keys
from admitdiff.data.stats import compute_stats, load_stats, slice_stats
from admitdiff.data.store import EpisodeStore

sys.path.insert(0, str(Path(__file__).parent))
from data_helpers import TASK, make_episode, make_meta  # noqa: E402


@pytest.fixture()
def store(tmp_path):
    s = EpisodeStore.create(tmp_path / "s", TASK)
    gen = torch.Generator().manual_seed(0)
    for e, n in enumerate((6, 9, 7)):
        ep = make_episode(e, n)
        # a large offset plus unit noise: the variance must survive the offset (no catastrophic cancellation)
        ep[keys.WRENCH] = 1.0e4 + torch.randn(n, 6, generator=gen)
        s.append_episode(ep, make_meta(e, success=e != 1))
    return s


def test_stats_match_direct_computation_over_successful_episodes(store):
    stats = compute_stats(store)
    default_keys = {name.rsplit(".", 1)[0] for name in stats}
    assert default_keys == {keys.EE_POS, keys.EE_ROT6D, keys.FINGERS, keys.WRENCH, keys.ACTION, keys.OBJECT_STATE,
                            "pos_cmd", "gains", keys.IMAGE_GLOBAL, keys.IMAGE_PALM}   # no int/bool extras
    # images: per channel over every pixel, in [0, 1]; each frame of episode e is the grey level step + 7 e
    # (palm: + 1), so episodes 0 and 2 hold the levels 0..5 and 14..20
    for key, shift in ((keys.IMAGE_GLOBAL, 0), (keys.IMAGE_PALM, 1)):
        levels = [v + shift for v in [*range(0, 6), *range(14, 21)]]
        for stat, want in (("min", min(levels)), ("max", max(levels)), ("mean", statistics.fmean(levels)),
                           ("std", statistics.pstdev(levels))):
            assert stats[f"{key}.{stat}"].shape == (3,)
            torch.testing.assert_close(stats[f"{key}.{stat}"], torch.full((3,), want / 255), rtol=1e-5, atol=1e-7)
    for key in default_keys - {keys.IMAGE_GLOBAL, keys.IMAGE_PALM}:
        x = torch.cat([store.episode(i)[key] for i in (0, 2)]).double()   # episode 1 failed: excluded
        assert stats[f"{key}.min"].dtype == torch.float32 and stats[f"{key}.min"].shape == (x.shape[1],)
        torch.testing.assert_close(stats[f"{key}.min"], x.min(0).values.float())
        torch.testing.assert_close(stats[f"{key}.max"], x.max(0).values.float())
        torch.testing.assert_close(stats[f"{key}.mean"], x.mean(0).float())
        torch.testing.assert_close(stats[f"{key}.std"], x.std(0, correction=0).float(), rtol=1e-5, atol=1e-6)
    assert (stats[f"{keys.WRENCH}.std"] > 0.5).all()   # unit noise on a 1e4 offset
    assert torch.equal(stats["gains.std"], torch.zeros(3))

    loaded = load_stats(store.root)
    assert set(loaded) == set(stats) and all(torch.equal(loaded[k], stats[k]) for k in stats)
    with safe_open(str(store.root / "stats.safetensors"), framework="pt") as fh:   # plain safetensors, no pickle
        meta = fh.metadata()
    assert json.loads(meta["episodes"]) == [0, 2] and meta["num_steps"] == str(6 + 7)


def test_include_failed_and_slices(store):
    stats = compute_stats(store, [keys.ACTION], include_failed=True, save=False)
    x = torch.cat([store.episode(i)[keys.ACTION] for i in range(3)])
    torch.testing.assert_close(stats[f"{keys.ACTION}.max"], x.max(0).values)
    parts = slice_stats(stats)
    assert set(parts) == {"pos", "rot6d", "fingers", "force"}
    assert torch.equal(parts["force"]["mean"], stats[f"{keys.ACTION}.mean"][keys.ACTION_FORCE])
    assert parts["fingers"]["std"].shape == (keys.FINGER_DIM,)
    assert not (store.root / "stats.safetensors").exists()


def test_key_errors(store):
    with pytest.raises(ValueError, match=r"no stats for 'extra/count': not a float key or a camera image"):
        compute_stats(store, ["extra/count"])
    with pytest.raises(KeyError, match="'velocity' is not in the store"):
        compute_stats(store, ["velocity"])
    with pytest.raises(FileNotFoundError, match="compute_stats"):
        load_stats(store.root)
    compute_stats(store, [keys.ACTION, keys.EE_POS])
    assert set(load_stats(store.root, [keys.EE_POS])) == {f"{keys.EE_POS}.{s}" for s in ("min", "max", "mean", "std")}
    with pytest.raises(KeyError, match=r"no 'wrench.min'.*\['action', 'ee_pos'\]"):
        load_stats(store.root, [keys.WRENCH])
