"""Policy models (no Lightning, no wandb): encoders, the conditional U-Net with fusion and heads, EDM, CTM,
DDPM, the normalizer and the policy facade. See ``policy.AdmitDiffPolicy`` for the entry point."""

from admitdiff.models.config import (CTMConfig, DDPMConfig, EDMConfig, EncoderConfig, HEAD_SLICES, PolicyConfig,
                                     UNetConfig)
from admitdiff.models.normalizer import MinMaxNormalizer
from admitdiff.models.policy import AdmitDiffPolicy

__all__ = ["AdmitDiffPolicy", "PolicyConfig", "EncoderConfig", "UNetConfig", "EDMConfig", "CTMConfig", "DDPMConfig",
           "HEAD_SLICES", "MinMaxNormalizer"]
