"""Min-max normalizer to [-1, 1] for actions and low-dimensional observations (Diffusion Policy convention).

Built from the data store's stats dict (flat keys ``"{key}.min"``, ``"{key}.max"``, ...). The ranges are
registered buffers, so they travel inside the model's ``state_dict`` (checkpoint and ``model.safetensors``).
Images are not normalized here: the image encoder scales uint8 to [0, 1] itself.

    x_n = (x - center) / scale,   center = (max + min) / 2,   scale = (max - min) / 2
    x   = x_n * scale + center

A dimension whose range is below ``range_eps`` (a constant in the data) gets ``scale = 1`` on the way in: it
maps to 0 at the constant and passes deviations through unscaled instead of dividing by ~0. On the way out
(``unnormalize``) such a dimension is PINNED to its constant: the data says nothing else about it, and a
sampler's leftover noise there would otherwise come out as-is (measured: +-1 rad on the LEAP abduction
joints the drawer demonstrations hold at exactly 0, enough to spread the hooking fingers).
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import Tensor, nn


def unit_stats(dims: Mapping[str, int], image_channels: Mapping[str, int] | None = None) -> dict[str, Tensor]:
    """Stats of range [-1, 1] for each key (``dims``: key -> dim, e.g. ``PolicyConfig.normalized_dims()``):
    the normalizer is then the identity; with ``image_channels`` (camera key -> C, ``PolicyConfig.image_channels()``)
    channel mean 0 and std 1, so the image encoders see the pixels / 255 as they are. For benchmarks and tests
    with synthetic data."""
    out: dict[str, Tensor] = {}
    for k, d in dims.items():
        out[f"{k}.min"], out[f"{k}.max"] = -torch.ones(int(d)), torch.ones(int(d))
    for k, c in (image_channels or {}).items():
        out[f"{k}.mean"], out[f"{k}.std"] = torch.zeros(int(c)), torch.ones(int(c))
    return out


class _Range(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        # NaN until fitted: using an unfitted normalizer raises instead of silently passing data through.
        self.register_buffer("center", torch.full((dim,), float("nan")))
        self.register_buffer("scale", torch.full((dim,), float("nan")))
        self.register_buffer("out_scale", torch.full((dim,), float("nan")))  # 0 on constant dims


class MinMaxNormalizer(nn.Module):
    """Per-key affine map to [-1, 1]. ``dims`` maps each key to its feature dim (the trailing axis)."""

    def __init__(self, dims: Mapping[str, int], range_eps: float = 1e-4) -> None:
        super().__init__()
        for k in dims:
            if "." in k or not k:
                raise ValueError(f"normalizer key {k!r} must be a non-empty name without '.'")
        self.dims = dict(dims)
        self.range_eps = float(range_eps)
        self.ranges = nn.ModuleDict({k: _Range(int(d)) for k, d in self.dims.items()})

    @classmethod
    def from_stats(cls, stats: Mapping[str, Tensor], dims: Mapping[str, int], range_eps: float = 1e-4
                   ) -> "MinMaxNormalizer":
        norm = cls(dims, range_eps)
        norm.load_stats(stats)
        return norm

    @torch.no_grad()
    def load_stats(self, stats: Mapping[str, Tensor]) -> None:
        """Fill the ranges from ``stats``. A stat with more dims than the key uses its leading dims
        (the 28-d action stats for a 25-d baseline, the 6-d wrench stats for a force-only obs)."""
        for k, d in self.dims.items():
            lo, hi = (self._stat(stats, f"{k}.{s}") for s in ("min", "max"))
            if lo.shape != hi.shape or lo.dim() != 1 or lo.shape[0] < d:
                raise ValueError(f"stats for {k!r}: expected 1-d min/max with >= {d} entries, got "
                                 f"min {tuple(lo.shape)}, max {tuple(hi.shape)}")
            lo, hi = lo[:d].double(), hi[:d].double()
            if not (torch.isfinite(lo).all() and torch.isfinite(hi).all()):
                raise ValueError(f"stats for {k!r} contain non-finite values: min {lo.tolist()}, max {hi.tolist()}")
            if (hi < lo).any():
                raise ValueError(f"stats for {k!r}: max < min at dims {torch.nonzero(hi < lo).flatten().tolist()}")
            half = (hi - lo) / 2
            constant = half < self.range_eps / 2
            r = self.ranges[k]
            r.center.copy_(((hi + lo) / 2).to(r.center.dtype))
            r.scale.copy_(torch.where(constant, torch.ones_like(half), half).to(r.scale.dtype))
            r.out_scale.copy_(torch.where(constant, torch.zeros_like(half), half).to(r.out_scale.dtype))

    @staticmethod
    def _stat(stats: Mapping[str, Tensor], name: str) -> Tensor:
        if name not in stats:
            raise KeyError(f"normalizer stats: missing key {name!r}; available: {sorted(stats)}")
        return torch.as_tensor(stats[name])

    @property
    def is_fitted(self) -> bool:
        return all(bool(torch.isfinite(r.center).all()) for r in self.ranges.values())

    def _range(self, key: str, x: Tensor) -> _Range:
        if key not in self.ranges:
            raise KeyError(f"normalizer has no key {key!r}; it normalizes {sorted(self.ranges)}")
        r = self.ranges[key]
        if not bool(torch.isfinite(r.center).all()):
            raise RuntimeError(f"normalizer for {key!r} is not fitted: call load_stats(stats) first")
        if x.shape[-1] != r.center.shape[0]:
            raise ValueError(f"{key}: expected trailing dim {r.center.shape[0]}, got shape {tuple(x.shape)}")
        return r

    def normalize(self, key: str, x: Tensor) -> Tensor:
        r = self._range(key, x)
        return (x - r.center) / r.scale

    def unnormalize(self, key: str, x: Tensor) -> Tensor:
        """Inverse of :meth:`normalize`, except that constant dimensions come out as their constant."""
        r = self._range(key, x)
        return x * r.out_scale + r.center
