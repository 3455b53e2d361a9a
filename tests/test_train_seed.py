"""Preset.train_seed reaches LightningCLI's seed_everything: the same seed builds the same initial network,
another seed a different one (the weights LightningCLI instantiates, nothing trained)."""

import dataclasses

import pytest
import torch

from admitdiff.pipeline import PRESETS, Preset, train_overrides
from admitdiff.training.cli import cli_main
from training_helpers import make_store


def _initial_weights(tmp_path, seed: int) -> list[torch.Tensor]:
    store = tmp_path / "store"
    if not store.exists():
        make_store(store)
    preset = dataclasses.replace(PRESETS["smoke"], train_seed=seed)
    args = train_overrides("drawer", "admitdiff_teacher", preset, store, tmp_path / f"run{seed}", tmp_path)
    assert args[args.index("--seed_everything") + 1] == str(seed)
    cli = cli_main(args[1:], run=False)     # without the "fit" subcommand: instantiate only
    assert cli.config["seed_everything"] == seed
    return [p.detach().clone() for p in cli.model.parameters()]


def test_train_seed_changes_the_initial_network_and_only_it(tmp_path):
    a, a_again, b = (_initial_weights(tmp_path, s) for s in (0, 0, 7))
    assert all(torch.equal(x, y) for x, y in zip(a, a_again))
    assert any(not torch.equal(x, y) for x, y in zip(a, b))


def test_train_seed_is_validated():
    with pytest.raises(ValueError, match="train_seed"):
        Preset("x", train_seed=-1)
