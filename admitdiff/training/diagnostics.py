"""Fixed-reference measurements of a training module on a batch of windows, and a loader that repeats one
batch: for the over-fitting tests and ``tools/distill_tiny.py``. Every measurement uses fixed noise (seeded
generators), so two calls are comparable.

Units: normalized action space (the [-1, 1] min-max normalization of the store's stats).
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from admitdiff import keys
from admitdiff.models import CTMConfig, DDPMConfig, EDMConfig, EncoderConfig, PolicyConfig, UNetConfig, edm
from admitdiff.models.policy import AdmitDiffPolicy


def tiny_policy_config(**kw) -> PolicyConfig:
    """The low-dim policy of the over-fitting tests and ``tools/distill_tiny.py``, small enough for a CPU;
    ``kw`` overrides fields. down_dims[0] >= 2 D keeps DP's U-Net (whose last up level reconstructs T from
    T/2 positions) free of an information bottleneck."""
    base = dict(task="drawer", cameras=(), unet=UNetConfig(down_dims=(64, 128), time_embed_dim=32),
                encoder=EncoderConfig(lowdim_hidden_dim=32, lowdim_feature_dim=16), edm=EDMConfig(num_steps=4),
                ctm=CTMConfig(num_bins=20), ddpm=DDPMConfig(num_inference_steps=10))
    base.update(kw)
    return PolicyConfig(**base)


def module_loss(module, batch: Mapping[str, Tensor], key: str = "loss", seed: int = 0) -> float:
    """One term (``loss``, ``ctm``, ``dsm``, per-head ...) of ``module.compute_losses`` on ``batch``, eval mode,
    noise and times from ``seed``."""
    module.eval()
    with torch.no_grad():
        return float(module.compute_losses(module.online, batch, torch.Generator().manual_seed(seed))[key])


def sampled_mse(policy: AdmitDiffPolicy, batch: Mapping[str, Tensor], seed: int = 0) -> float:
    """MSE of chunks sampled by ``policy`` (its own sampler) vs the windows' ground truth, over real (unpadded)
    steps."""
    policy.eval()
    with torch.no_grad():
        chunk = policy.predict_chunk(batch, torch.Generator().manual_seed(seed))
    d = policy.config.action_dim
    pred = policy.normalizer.normalize(keys.ACTION, chunk[..., :d])
    gt = policy.normalizer.normalize(keys.ACTION, batch[keys.ACTION][..., :d])
    m = batch[keys.PAD_MASK].float()[..., None]                     # (B, T, 1)
    return float(((pred - gt) ** 2 * m).sum() / (m.sum() * d))


def distillation_gap(module, batch: Mapping[str, Tensor], ode_steps: int = 40, seed: int = 1) -> float:
    """MSE between a StudentModule's one jump sigma_max -> sigma_min and its frozen teacher's own PF-ODE solve
    (Heun, ``ode_steps``, EDM Alg. 1) from the same noise: what CTM distillation minimizes, against a fixed
    reference (the training loss L_CTM compares with a moving target network)."""
    s, t = module.online.eval(), module.teacher.eval()
    e = t.config.edm
    b = len(batch)
    with torch.no_grad():
        noise = torch.randn((b, t.config.pred_horizon, t.config.action_dim),
                            generator=torch.Generator().manual_seed(seed)) * e.sigma_max    # (B, T, D)
        ode = edm.sample_heun(t.denoise, noise, edm.karras_sigmas(ode_steps, e.sigma_min, e.sigma_max, e.rho),
                              t.net.encoder(t.prepare_obs(batch)))
        jump = s.jump(noise, torch.full((b,), e.sigma_max), torch.full((b,), e.sigma_min),
                      s.net.encoder(s.prepare_obs(batch)))
    return float(((jump - ode) ** 2).mean())


class FixedBatches(Dataset):
    """The same batch of windows ``n`` times: a tiny fixed training set."""

    def __init__(self, batch, n: int) -> None:
        self.batch, self.n = batch, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i):
        return self.batch


def _same(b):
    return b


def fixed_loader(batch, n: int) -> DataLoader:
    """A DataLoader yielding ``batch`` (already batched) ``n`` times, for ``Trainer.fit`` over a fixed set."""
    return DataLoader(FixedBatches(batch, n), batch_size=None, collate_fn=_same)
