"""Tiny synthetic episode stores (``admitdiff.data.synthetic``) and policy configs for the training tests."""

from __future__ import annotations

from admitdiff.data.synthetic import LOWDIM_KEYS, make_episode, make_store
from admitdiff.models import CTMConfig, DDPMConfig, EDMConfig, EncoderConfig, PolicyConfig, UNetConfig

__all__ = ["LOWDIM_KEYS", "make_episode", "make_store", "tiny_config"]


def tiny_config(**kw) -> PolicyConfig:
    """Low-dim policy small enough for CPU tests. down_dims[0] >= 2 D keeps DP's U-Net (whose last up level
    reconstructs T from T/2 positions) free of an information bottleneck."""
    base = dict(task="drawer", cameras=(), unet=UNetConfig(down_dims=(64, 128), time_embed_dim=32),
                encoder=EncoderConfig(lowdim_hidden_dim=32, lowdim_feature_dim=16), edm=EDMConfig(num_steps=4),
                ctm=CTMConfig(num_bins=20), ddpm=DDPMConfig(num_inference_steps=10))
    base.update(kw)
    return PolicyConfig(**base)
