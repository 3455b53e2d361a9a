"""Tiny synthetic episode stores (``admitdiff.data.synthetic``) and the CPU-sized policy config
(``admitdiff.training.diagnostics.tiny_policy_config``, shared with tools/distill_tiny.py) for the training tests."""

from __future__ import annotations

from admitdiff.data.synthetic import LOWDIM_KEYS, make_episode, make_store
from admitdiff.training.diagnostics import tiny_policy_config as tiny_config

__all__ = ["LOWDIM_KEYS", "make_episode", "make_store", "tiny_config"]
