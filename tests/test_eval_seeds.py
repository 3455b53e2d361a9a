"""The evaluation's world seeds: from (split, seed) alone, distinct, prefix-stable, dev and test never shared."""

import pytest

from admitdiff.envs.base import EPISODE_SEED_MIN
from admitdiff.evaluation.rollout import evaluation_seeds, shares


def test_dev_and_test_seeds_are_disjoint_and_prefix_stable():
    dev, test = evaluation_seeds(0, 200), evaluation_seeds(0, 200, "test")
    assert len(set(dev)) == 200 and len(set(test)) == 200
    assert all(s % 2 == 0 for s in dev) and all(s % 2 == 1 for s in test)   # never the same world
    assert min(dev + test) >= EPISODE_SEED_MIN and max(dev + test) < 2**31
    assert evaluation_seeds(0, 20) == dev[:20] and evaluation_seeds(0, 50, "test") == test[:50]
    assert not set(evaluation_seeds(1, 200)) & set(dev)      # another evaluation seed: other worlds
    with pytest.raises(ValueError, match="split"):
        evaluation_seeds(0, 5, "val")


def test_shares_deal_every_seed_once():
    seeds = list(range(7))
    assert shares(seeds, 3) == [[0, 3, 6], [1, 4], [2, 5]]
    assert shares(seeds[:2], 4) == [[0], [1]]                # no empty share: no idle env


def test_episode_outcomes():
    from admitdiff.evaluation.rollout import episode_outcome

    assert episode_outcome("drawer", True, True) == "success"
    assert episode_outcome("drawer", False, False) == "time-out"        # ran to the time limit
    assert episode_outcome("draw", False, True) == "broken tip"         # the env ended it on the task's failure
    assert episode_outcome("insertion", False, True) == "jam"
    assert episode_outcome("robosuite:wipe", False, True) == "early termination"
    with pytest.raises(RuntimeError, match="no failure outcome"):
        episode_outcome("drawer", False, True)                          # the drawer has no failure that ends it
