"""Observation encoders (paper, Policy Design): a ResNet per camera (ResNet-18 in the paper), a 3-layer MLP for
the low-dim obs.

The features of the ``To`` observation steps are concatenated into one global conditioning vector
(B, To * F) that conditions the noise network through FiLM (see ``unet1d``).

Images arrive as uint8 (B, To, C, H, W), are scaled to [0, 1] here and normalised per channel with the training
images' mean and std (``ImageEncoder.set_stats``). Cropping is a separate step
(:meth:`ObservationEncoder.crop`) so that CTM distillation can crop ONCE and feed the same pixels to the
student, its target network and the teacher (each with its own encoder weights).
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import Tensor, nn
from torchvision.models.resnet import BasicBlock

from admitdiff.models import rng
from admitdiff.models.config import EncoderConfig, PolicyConfig


def _group_norm(channels_per_group: int):
    """GroupNorm(C // g, C) in place of BatchNorm2d(C): batch statistics break with small batches and EMA weights."""
    return lambda c: nn.GroupNorm(max(1, c // channels_per_group), c)


class ResNet(nn.Module):
    """torchvision's ResNet of ``BasicBlock``s with any stage widths and depths, GroupNorm throughout.

    The module names are torchvision's (``conv1, bn1, maxpool, layer1 ...``), so ``widths=(64, 128, 256, 512),
    blocks=(2, 2, 2, 2)`` is ResNet-18 parameter for parameter (He et al. 2016; tests load torchvision's weights
    into it). The stem divides the side by 4, every later stage by 2 more. (N, C, h, w) -> (N, widths[-1], h', w').
    """

    def __init__(self, in_channels: int, widths: tuple[int, ...], blocks: tuple[int, ...],
                 channels_per_group: int) -> None:
        super().__init__()
        norm = _group_norm(channels_per_group)
        self.conv1 = nn.Conv2d(in_channels, widths[0], kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = norm(widths[0])
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.num_stages = len(widths)
        inplanes = widths[0]
        for i, (width, depth) in enumerate(zip(widths, blocks)):
            layers = []
            for j in range(depth):
                stride = 2 if i > 0 and j == 0 else 1
                down = None
                if stride != 1 or inplanes != width:
                    down = nn.Sequential(nn.Conv2d(inplanes, width, 1, stride=stride, bias=False), norm(width))
                layers.append(BasicBlock(inplanes, width, stride, down, norm_layer=norm))
                inplanes = width
            setattr(self, f"layer{i + 1}", nn.Sequential(*layers))

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        for i in range(self.num_stages):
            x = getattr(self, f"layer{i + 1}")(x)
        return x


class SpatialSoftmax(nn.Module):
    """Keypoints from a feature map (Levine et al. 2016; robomimic / Diffusion Policy's image pooling): a 1x1 conv
    to K maps, a softmax over each map's pixels, and the expected (x, y) in [-1, 1]: (N, C, h, w) -> (N, 2K)."""

    def __init__(self, in_channels: int, num_keypoints: int) -> None:
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, kernel_size=1)

    def forward(self, x: Tensor) -> Tensor:
        h, w = x.shape[-2:]
        attn = self.keypoints(x).flatten(2).softmax(dim=-1)                    # (N, K, h * w)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h, device=x.device, dtype=x.dtype),
                                torch.linspace(-1, 1, w, device=x.device, dtype=x.dtype), indexing="ij")
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)          # (h * w, 2)
        return (attn @ grid).flatten(1)                                        # (N, 2K)


class ImageEncoder(nn.Module):
    """One camera: per-channel normalisation, a GroupNorm ResNet, then a pooled head.
    (N, C, h, w) float in [0, 1] -> (N, out_dim).

    ``pool="avg"``: global average pooling, ``out_dim = widths[-1]`` (512 for ResNet-18, the paper's encoder);
    ``"spatial_softmax"``: :class:`SpatialSoftmax` keypoints and a linear layer to ``image_feature_dim`` (Diffusion
    Policy's head, which keeps where things are). The channel mean / std of the training images (``image_mean``,
    ``image_std``, NaN until :meth:`set_stats`) are buffers, so they travel with the export like the normalizers.
    """

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        c = config.image_shape[0]
        self.net = ResNet(c, config.widths, config.blocks, config.channels_per_group)
        if config.pool == "avg":
            self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten())
            self.out_dim = config.widths[-1]
        else:
            self.pool = nn.Sequential(SpatialSoftmax(config.widths[-1], config.num_keypoints),
                                      nn.Linear(2 * config.num_keypoints, config.image_feature_dim))
            self.out_dim = config.image_feature_dim
        self.register_buffer("image_mean", torch.full((c,), float("nan")))
        self.register_buffer("image_std", torch.full((c,), float("nan")))

    @torch.no_grad()
    def set_stats(self, mean: Tensor, std: Tensor) -> None:
        """Channel mean / std of the training images, in [0, 1] units ((C,) each)."""
        mean, std = torch.as_tensor(mean).flatten(), torch.as_tensor(std).flatten()
        if mean.shape != self.image_mean.shape or std.shape != self.image_std.shape:
            raise ValueError(f"image stats: expected ({self.image_mean.shape[0]},) mean and std, got "
                             f"{tuple(mean.shape)} and {tuple(std.shape)}")
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all()):
            raise ValueError(f"image stats are not finite: mean {mean.tolist()}, std {std.tolist()}")
        self.image_mean.copy_(mean)
        # a flat channel (one colour everywhere) would divide by ~0: 1/255, one grey level, is the floor
        self.image_std.copy_(std.clamp(min=1.0 / 255))

    def forward(self, image: Tensor) -> Tensor:
        if not bool(torch.isfinite(self.image_mean).all()):
            raise RuntimeError("image encoder: no image stats (call policy.set_stats with the store's stats)")
        x = (image - self.image_mean[:, None, None]) / self.image_std[:, None, None]
        return self.pool(self.net(x))  # (N, out_dim)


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
        self.images = nn.ModuleDict({k: ImageEncoder(enc) for k in self.camera_keys})
        self.lowdim = LowDimEncoder(sum(self.lowdim_dims.values()), enc.lowdim_hidden_dim, enc.lowdim_feature_dim)
        self.feature_dim = sum(m.out_dim for m in self.images.values()) + enc.lowdim_feature_dim
        self.cond_dim = config.obs_horizon * self.feature_dim

    def set_stats(self, stats: Mapping[str, Tensor]) -> None:
        """Every camera's channel stats from the store's stats (``"{camera_key}.mean"`` / ``".std"``, (C,))."""
        for key, enc in self.images.items():
            missing = [f"{key}.{s}" for s in ("mean", "std") if f"{key}.{s}" not in stats]
            if missing:
                raise KeyError(f"the stats have no {missing}: the store's stats predate image statistics; "
                               "recompute them (`admitdiff collect` with nothing left to collect does)")
            enc.set_stats(stats[f"{key}.mean"], stats[f"{key}.std"])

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
            parts.append(self.images[key](x).reshape(b, to, -1))   # (B, To, out_dim)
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
