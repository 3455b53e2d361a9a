"""Noise network: Diffusion Policy's ConditionalUnet1D (Chi et al. 2023) with the paper's two additions.

    sample (B, T=16, D) , time label (B,) , [stop-time label (B,)] , global cond (B, G)  ->  (B, T=16, D)

* Residual blocks Conv1d-GroupNorm-Mish, each FiLM-conditioned (per-channel scale and bias predicted from
  [time embedding | global observation cond]).
* Multi-level feature fusion: the output of EVERY up-sampling level is projected (1x1 conv) to the first
  level's channel count, resampled to length T and fused (sum or concat + 1x1 conv) before prediction.
* Multiple prediction heads: one 4-conv head per action group (pose 9, fingers 16, force 3), outputs
  concatenated in the action layout of keys.py.

Two time inputs (CTM's pi(A_t, t, s)): ``two_time=True`` adds an embedding of the stop time ``s`` to the
embedding of ``t``. The last layer of the ``s`` embedding is ZERO-initialized, so a student built with
``two_time=True`` and loaded from a one-time teacher's weights computes exactly the teacher's function
until training moves it (the only new parameters are ``s_embed.*``).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from admitdiff.models.config import UNetConfig
from admitdiff.models.heads import Conv1dBlock, MultiHead, MultiLevelFusion, SingleHead


class SinusoidalPosEmb(nn.Module):
    """Transformer sinusoidal embedding of a scalar per sample: (B,) -> (B, dim) = [sin | cos]."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / max(half - 1, 1))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        arg = x.float()[:, None] * self.freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


def _time_mlp(dim: int) -> nn.Sequential:
    return nn.Sequential(SinusoidalPosEmb(dim), nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))


def _upsample(channels: int, kind: str) -> nn.Module:
    """Double the length (B, C, T) -> (B, C, 2T): Diffusion Policy's transposed conv, or a nearest-neighbour
    repeat and a 3-tap conv (no period-2 pattern by construction; ``UNetConfig.upsample``)."""
    if kind == "nearest":
        return nn.Sequential(nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv1d(channels, channels, 3, padding=1))
    return nn.ConvTranspose1d(channels, channels, 4, stride=2, padding=1)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM in between and a residual (1x1 conv when channels change)."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.out_ch = out_ch
        self.blocks = nn.ModuleList([Conv1dBlock(in_ch, out_ch, kernel_size, n_groups),
                                     Conv1dBlock(out_ch, out_ch, kernel_size, n_groups)])
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))  # FiLM scale | bias
        self.residual = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        out = self.blocks[0](x)                                          # (B, out, T)
        film = self.cond_encoder(cond).reshape(cond.shape[0], 2, self.out_ch, 1)
        out = film[:, 0] * out + film[:, 1]
        out = self.blocks[1](out)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """See the module docstring. ``heads`` maps head name -> output dim in action-layout order; with
    ``config.multi_head=False`` a single DP output conv produces ``input_dim`` channels."""

    def __init__(self, input_dim: int, global_cond_dim: int, length: int, config: UNetConfig,
                 heads: dict[str, int] | None = None, two_time: bool = False, time_scale: float = 1.0) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.global_cond_dim = global_cond_dim
        self.length = length
        self.two_time = two_time
        self.time_scale = float(time_scale)
        dims = (input_dim, *config.down_dims)
        k, g = config.kernel_size, config.n_groups
        tdim = config.time_embed_dim
        self.t_embed = _time_mlp(tdim)
        if two_time:
            self.s_embed = _time_mlp(tdim)
            nn.init.zeros_(self.s_embed[-1].weight)
            nn.init.zeros_(self.s_embed[-1].bias)
        cond_dim = tdim + global_cond_dim
        in_out = list(zip(dims[:-1], dims[1:]))
        n_levels = len(in_out)

        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(in_out):
            last = i == n_levels - 1
            self.down.append(nn.ModuleList([
                ConditionalResidualBlock1D(cin, cout, cond_dim, k, g),
                ConditionalResidualBlock1D(cout, cout, cond_dim, k, g),
                nn.Conv1d(cout, cout, 3, stride=2, padding=1) if not last else nn.Identity(),
            ]))
        mid = dims[-1]
        self.mid = nn.ModuleList([ConditionalResidualBlock1D(mid, mid, cond_dim, k, g),
                                  ConditionalResidualBlock1D(mid, mid, cond_dim, k, g)])
        self.up = nn.ModuleList()
        up_channels = []
        for cin, cout in reversed(in_out[1:]):
            self.up.append(nn.ModuleList([
                ConditionalResidualBlock1D(cout * 2, cin, cond_dim, k, g),
                ConditionalResidualBlock1D(cin, cin, cond_dim, k, g),
                _upsample(cin, config.upsample),
            ]))
            up_channels.append(cin)
        start = dims[1]
        # Diffusion Policy's up path never consumes the first (full-length) level's skip, so every
        # per-step detail of the noisy sample must cross the T/2 level; narrow networks then learn some
        # action dims (e.g. 16 finger joints) very slowly. The full-length skip closes that gap.
        self.skip0 = (ConditionalResidualBlock1D(2 * start, start, cond_dim, k, g)
                      if config.full_res_skip and n_levels > 1 else None)
        self.fusion = (MultiLevelFusion(up_channels, start, length, config.fusion)
                       if config.multi_level_fusion and up_channels else None)
        if config.multi_head:
            heads = dict(heads or {"action": input_dim})
            if sum(heads.values()) != input_dim:
                raise ValueError(f"head dims {heads} sum to {sum(heads.values())}, expected input_dim={input_dim}")
            self.head = MultiHead(start, heads, k)
        else:
            self.head = SingleHead(start, input_dim, k, g)

    def _labels(self, label: Tensor | float, batch: int, name: str, ref: Tensor) -> Tensor:
        label = torch.as_tensor(label, dtype=ref.dtype, device=ref.device)
        if label.dim() == 0:
            label = label.expand(batch)
        if label.shape != (batch,):
            raise ValueError(f"{name}: expected a scalar or shape ({batch},), got {tuple(label.shape)}")
        return label

    def forward(self, sample: Tensor, t: Tensor | float, global_cond: Tensor, s: Tensor | float | None = None
                ) -> Tensor:
        """sample (B, T, D), t (B,) noise label, global_cond (B, G), s (B,) stop-time label -> (B, T, D)."""
        if sample.dim() != 3 or sample.shape[1:] != (self.length, self.input_dim):
            raise ValueError(f"sample: expected (B, T={self.length}, D={self.input_dim}), got {tuple(sample.shape)}")
        b = sample.shape[0]
        if global_cond.shape != (b, self.global_cond_dim):
            raise ValueError(f"global_cond: expected ({b}, {self.global_cond_dim}), got {tuple(global_cond.shape)}")
        emb = self.t_embed(self.time_scale * self._labels(t, b, "t", sample))    # (B, tdim)
        if self.two_time:
            if s is None:
                raise ValueError("this network takes two times (CTM student): pass the stop-time label s")
            emb = emb + self.s_embed(self.time_scale * self._labels(s, b, "s", sample))
        elif s is not None:
            raise ValueError("this network takes one time (teacher); got a stop-time label s")
        cond = torch.cat([emb, global_cond], dim=-1)                            # (B, tdim + G)

        x = sample.transpose(1, 2)                                              # (B, D, T)
        skips = []
        for res1, res2, downsample in self.down:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for res in self.mid:
            x = res(x, cond)
        levels = []
        for res1, res2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = res2(res1(x, cond), cond)
            x = upsample(x)
            levels.append(x)                                                    # (B, C_level, T_level)
        if self.fusion is not None:
            x = self.fusion(levels)                                             # (B, C0, T)
        if self.skip0 is not None:
            x = self.skip0(torch.cat([x, skips[0]], dim=1), cond)               # (B, C0, T)
        return self.head(x).transpose(1, 2)                                     # (B, T, D)
