"""A tiny untrained drawer policy whose outputs land in a small box around the home pose (evaluation tests)."""

from __future__ import annotations

import torch

from admitdiff import keys
from admitdiff.models.config import CTMConfig, EDMConfig, EncoderConfig, PolicyConfig, UNetConfig
from admitdiff.models.policy import AdmitDiffPolicy


def tiny_drawer_policy(ta: int, sampler: str = "teacher", init_seed: int = 0) -> AdmitDiffPolicy:
    """``sampler``: "teacher" (2 Heun steps: noise only at the start) or "student" (3-step CTM gamma
    sampling, gamma 0.5: fresh noise at every step too). The weights are drawn from ``init_seed`` (the same
    policy in every process), without touching torch's global RNG."""
    ctm = CTMConfig(sample_sigmas=(2.0, 0.5), gamma=0.5) if sampler == "student" else CTMConfig()
    cfg = PolicyConfig(method="admitdiff", sampler=sampler, task="drawer", cameras=(), object_state_dim=3,
                       action_horizon=ta, unet=UNetConfig(down_dims=(16, 32), time_embed_dim=16),
                       encoder=EncoderConfig(lowdim_hidden_dim=16, lowdim_feature_dim=8), edm=EDMConfig(num_steps=2),
                       ctm=ctm)
    with torch.random.fork_rng():
        torch.manual_seed(init_seed)
        pol = AdmitDiffPolicy(cfg)
    pol.set_stats(tiny_drawer_stats(cfg))
    return pol


def tiny_drawer_stats(cfg: PolicyConfig) -> dict[str, torch.Tensor]:
    """A normalizer that maps the network's [-1, 1] output onto a small box around the home pose."""
    stats = {}
    for key, dim in cfg.normalized_dims().items():
        lo, hi = -torch.ones(dim, dtype=torch.float64), torch.ones(dim, dtype=torch.float64)
        if key == keys.ACTION:
            lo[keys.ACTION_POS], hi[keys.ACTION_POS] = torch.tensor([0.40, -0.05, 0.25]), torch.tensor([0.50, 0.05, 0.35])
            lo[keys.ACTION_FINGERS], hi[keys.ACTION_FINGERS] = 0.0, 0.3
            lo[keys.ACTION_FORCE], hi[keys.ACTION_FORCE] = -1.0, 1.0
        stats[f"{key}.min"], stats[f"{key}.max"] = lo, hi
    return stats
