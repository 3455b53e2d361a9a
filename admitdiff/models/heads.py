"""Building blocks shared by the U-Net and the paper's two additions: multi-level fusion and prediction heads.

Paper (Policy Design): "we extract features from multiple levels during the upsampling process, normalizing
them to the same dimension and subsequently fusing them for final action prediction" and "each Multi-Head
Conv-Block consists of four convolutional layers designed to gradually reduce the number of input channels".
All tensors here are channels-first sequences (B, C, T).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def group_count(channels: int, n_groups: int) -> int:
    """Largest group count <= n_groups that divides ``channels`` (GroupNorm needs a divisor)."""
    return math.gcd(channels, n_groups)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, same length (Diffusion Policy)."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int = 8) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(group_count(out_ch, n_groups), out_ch),
            nn.Mish(),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.block(x)


class PredictionHead(nn.Module):
    """Four conv layers stepping the channels down C -> C/2 -> C/4 -> C/8 -> out: (B, C, T) -> (B, out, T).

    Conv1d -> Mish, WITHOUT GroupNorm: with C/8 channels a GroupNorm has one or a few channels per group
    and removes each sample's mean over time, i.e. the observation-dependent offset of the action the head
    must output. The widths never drop below ``out_dim`` (C/2^k floored at out_dim), so a narrow network
    has no rank bottleneck before the output (with C = 256 the widths are exactly 128, 64, 32)."""

    def __init__(self, in_ch: int, out_dim: int, kernel_size: int) -> None:
        super().__init__()
        pad = kernel_size // 2
        w = [in_ch] + [max(in_ch // 2 ** k, out_dim) for k in (1, 2, 3)]
        self.layers = nn.Sequential(
            nn.Conv1d(w[0], w[1], kernel_size, padding=pad), nn.Mish(),
            nn.Conv1d(w[1], w[2], kernel_size, padding=pad), nn.Mish(),
            nn.Conv1d(w[2], w[3], kernel_size, padding=pad), nn.Mish(),
            nn.Conv1d(w[3], out_dim, 1),
        )

        # linear read-out beside the conv stack (zero-initialized, so it starts as the plain stack): the
        # narrow Mish layers of a small network otherwise slow down learning the per-step detail
        self.skip = nn.Conv1d(in_ch, out_dim, 1)
        nn.init.zeros_(self.skip.weight)
        nn.init.zeros_(self.skip.bias)

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(x) + self.skip(x)


class SingleHead(nn.Module):
    """Diffusion Policy's plain output: Conv1dBlock(C, C) -> Conv1d(C, D, 1). Used by the baselines."""

    def __init__(self, in_ch: int, out_dim: int, kernel_size: int, n_groups: int = 8) -> None:
        super().__init__()
        self.layers = nn.Sequential(Conv1dBlock(in_ch, in_ch, kernel_size, n_groups), nn.Conv1d(in_ch, out_dim, 1))

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(x)


class MultiHead(nn.Module):
    """One :class:`PredictionHead` per action group; outputs concatenated in the given (layout) order.

    ``heads`` maps name -> output dim, in the order of the action layout (keys.py slices), so the
    concatenation along channels IS the action vector: pose (9) | fingers (16) | force (3).
    """

    def __init__(self, in_ch: int, heads: dict[str, int], kernel_size: int) -> None:
        super().__init__()
        self.heads = nn.ModuleDict({n: PredictionHead(in_ch, d, kernel_size) for n, d in heads.items()})

    def forward(self, x: Tensor) -> Tensor:
        return torch.cat([h(x) for h in self.heads.values()], dim=1)  # (B, D, T)


class MultiLevelFusion(nn.Module):
    """Project each up-sampling level's features with a 1x1 conv to ``out_ch`` channels, resample them
    (linear interpolation) to length ``length`` and fuse: ``sum`` or ``concat`` followed by a 1x1 conv."""

    def __init__(self, in_channels: list[int], out_ch: int, length: int, mode: str = "sum") -> None:
        super().__init__()
        if mode not in ("sum", "concat"):
            raise ValueError(f"fusion mode must be 'sum' or 'concat', got {mode!r}")
        self.length = length
        self.mode = mode
        self.proj = nn.ModuleList([nn.Conv1d(c, out_ch, 1) for c in in_channels])
        self.mix = nn.Conv1d(out_ch * len(in_channels), out_ch, 1) if mode == "concat" else None

    def forward(self, levels: list[Tensor]) -> Tensor:
        if len(levels) != len(self.proj):
            raise ValueError(f"MultiLevelFusion: expected {len(self.proj)} levels, got {len(levels)}")
        feats = []
        for proj, x in zip(self.proj, levels):
            y = proj(x)                                                   # (B, out_ch, T_level)
            if y.shape[-1] != self.length:
                y = F.interpolate(y, size=self.length, mode="linear", align_corners=False)
            feats.append(y)                                               # (B, out_ch, T)
        if self.mode == "sum":
            return torch.stack(feats, dim=0).sum(dim=0)
        return self.mix(torch.cat(feats, dim=1))
