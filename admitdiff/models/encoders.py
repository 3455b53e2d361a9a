"""Observation encoders (paper, Policy Design): ResNet-18 per camera, a 3-layer MLP for the low-dim obs.

The features of the ``To`` observation steps are concatenated into one global conditioning vector
(B, To * F) that conditions the noise network through FiLM (see ``unet1d``).

Images arrive as uint8 (B, To, C, H, W) and are scaled to [0, 1] here. Cropping is a separate step
(:meth:`ObservationEncoder.crop`) so that CTM distillation can crop ONCE and feed the same pixels to the
student, its target network and the teacher (each with its own encoder weights).
"""

from __future__ import annotations

from typing import Mapping

import torch
import torchvision
from torch import Tensor, nn

from admitdiff.models import rng
from admitdiff.models.config import PolicyConfig


def _replace_batchnorm(module: nn.Module, channels_per_group: int) -> None:
    """BatchNorm2d(C) -> GroupNorm(C // g, C): batch statistics break with small batches and EMA weights."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            c = child.num_features
            setattr(module, name, nn.GroupNorm(max(1, c // channels_per_group), c))
        else:
            _replace_batchnorm(child, channels_per_group)


class ImageEncoder(nn.Module):
    """ResNet-18 (torchvision, ``weights=None``), GroupNorm, global average pool: (N, C, h, w) float -> (N, 512)."""

    out_dim = 512

    def __init__(self, in_channels: int, channels_per_group: int = 16) -> None:
        super().__init__()
        net = torchvision.models.resnet18(weights=None)
        if in_channels != 3:
            net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        net.fc = nn.Identity()
        _replace_batchnorm(net, channels_per_group)
        self.net = net

    def forward(self, image: Tensor) -> Tensor:
        return self.net(image)  # (N, 512)


def random_crop(images: Tensor, size: tuple[int, int], generator: rng.Generator = None) -> Tensor:
    """One independent random crop per image: (N, C, H, W) -> (N, C, h, w), gathered without a Python loop.
    N is sample-major (B x To flattened from (B, To)), so a ``GlobalBatchRNG`` slices whole samples."""
    n, _, height, width = images.shape
    h, w = size
    top = rng.randint(0, height - h + 1, (n,), generator, device=images.device)
    left = rng.randint(0, width - w + 1, (n,), generator, device=images.device)
    rows = (top[:, None] + torch.arange(h, device=images.device))[:, :, None]      # (N, h, 1)
    cols = (left[:, None] + torch.arange(w, device=images.device))[:, None, :]     # (N, 1, w)
    idx = torch.arange(n, device=images.device)[:, None, None]
    return images.permute(0, 2, 3, 1)[idx, rows, cols].permute(0, 3, 1, 2)        # (N, C, h, w)


def center_crop(images: Tensor, size: tuple[int, int]) -> Tensor:
    height, width = images.shape[-2:]
    h, w = size
    top, left = (height - h) // 2, (width - w) // 2
    return images[..., top:top + h, left:left + w]


class LowDimEncoder(nn.Module):
    """3-layer MLP over the concatenated proprioception, force (and object state): (N, Din) -> (N, F)."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden_dim), nn.Mish(),
            nn.Linear(hidden_dim, hidden_dim), nn.Mish(),
            nn.Linear(hidden_dim, out_dim),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class ObservationEncoder(nn.Module):
    """All observations of a window -> global conditioning vector (B, To * feature_dim).

    Input ``obs``: mapping with, per camera key, uint8 (B, To, C, H, W) (or already cropped to the crop
    size) and, per low-dim key, NORMALIZED float (B, To, D_key). Keys beyond the config's are ignored.
    """

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        enc = config.encoder
        self.camera_keys = config.camera_keys
        self.lowdim_dims = config.lowdim_dims
        self.images = nn.ModuleDict({k: ImageEncoder(enc.image_shape[0], enc.channels_per_group)
                                     for k in self.camera_keys})
        self.lowdim = LowDimEncoder(sum(self.lowdim_dims.values()), enc.lowdim_hidden_dim, enc.lowdim_feature_dim)
        self.feature_dim = ImageEncoder.out_dim * len(self.camera_keys) + enc.lowdim_feature_dim
        self.cond_dim = config.obs_horizon * self.feature_dim

    # ---- checks -------------------------------------------------------------------------------------
    def _get(self, obs: Mapping[str, Tensor], key: str) -> Tensor:
        try:
            return obs[key]
        except KeyError:
            available = sorted(obs.keys()) if hasattr(obs, "keys") else "?"
            raise KeyError(f"observation key {key!r} missing (expected keys {sorted(self.config.obs_spec())}; "
                           f"got {available})") from None

    def _check_window(self, key: str, x: Tensor, trailing: tuple[int, ...]) -> None:
        to = self.config.obs_horizon
        if x.dim() != 2 + len(trailing) or x.shape[1] != to or tuple(x.shape[2:]) != tuple(trailing):
            raise ValueError(f"observation {key!r}: expected shape (B, To={to}, {', '.join(map(str, trailing))}), "
                             f"got {tuple(x.shape)}")

    def crop(self, obs: Mapping[str, Tensor], generator: rng.Generator = None) -> dict[str, Tensor]:
        """Crop every camera of ``obs`` (uint8 (B, To, C, H, W)): random in train mode, center in eval.
        Returns a new dict with the cropped images (other keys passed through by reference)."""
        out = {k: obs[k] for k in obs.keys()}
        c, h, w = self.config.encoder.image_shape
        crop = self.config.encoder.crop_shape
        for key in self.camera_keys:
            img = self._get(obs, key)
            self._check_window(key, img, (c, h, w))
            if img.dtype != torch.uint8:
                raise TypeError(f"observation {key!r}: expected uint8 images, got {img.dtype}")
            b, to = img.shape[:2]
            flat = img.reshape(b * to, c, h, w)
            flat = random_crop(flat, crop, generator) if self.training else center_crop(flat, crop)
            out[key] = flat.reshape(b, to, c, *crop)
        return out

    def forward(self, obs: Mapping[str, Tensor]) -> Tensor:
        """``obs`` with CROPPED images (see :meth:`crop`) -> (B, To * feature_dim)."""
        c = self.config.encoder.image_shape[0]
        crop = self.config.encoder.crop_shape
        parts = []
        for key in self.camera_keys:
            img = self._get(obs, key)
            self._check_window(key, img, (c, *crop))
            if img.dtype != torch.uint8:
                raise TypeError(f"observation {key!r}: expected uint8 images, got {img.dtype}")
            b, to = img.shape[:2]
            x = img.reshape(b * to, c, *crop).float() / 255.0      # (B*To, C, h, w) in [0, 1]
            parts.append(self.images[key](x).reshape(b, to, -1))   # (B, To, 512)
        low = []
        for key, d in self.lowdim_dims.items():
            x = self._get(obs, key)
            self._check_window(key, x, (d,))
            low.append(x)
        sizes = {k: int(obs[k].shape[0]) for k in (*self.camera_keys, *self.lowdim_dims)}
        if len(set(sizes.values())) != 1:
            raise ValueError(f"observation batch sizes differ: {sizes}")
        low = torch.cat(low, dim=-1)                               # (B, To, Din)
        b, to = low.shape[:2]
        parts.append(self.lowdim(low.reshape(b * to, -1)).reshape(b, to, -1))
        feats = torch.cat(parts, dim=-1)                           # (B, To, feature_dim)
        return feats.reshape(b, -1)                                # (B, To * feature_dim)
