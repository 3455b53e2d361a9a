"""Typed configuration of a policy: one ``PolicyConfig`` for AdmitDiff and the two baselines.

One config, one model, one policy facade (lerobot style). ``method`` picks the family:

    admitdiff   force in the observation, force head in the action (D = 28), multi-level fusion + heads,
                EDM teacher (``sampler="teacher"``) distilled into a CTM student (``sampler="student"``)
    cp          Consistency Policy baseline: no force anywhere (D = 25), plain DP U-Net output,
                EDM teacher + CTM student like AdmitDiff
    dp          Diffusion Policy baseline: no force (D = 25), DDPM (``sampler="ddpm"``), 100 steps

Every dataclass validates in ``__post_init__`` and names the bad field, the value and what was expected.
``PolicyConfig.to_dict`` / ``PolicyConfig.from_dict`` round-trip through plain JSON types (the export format).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

from admitdiff import keys

# Literal types let the CLI (jsonargparse) reject a bad name while parsing, listing the choices.
CameraName = Literal["global", "palm"]
TaskName = Literal["insertion", "door", "drawer", "wipe", "draw", "robosuite:door", "robosuite:wipe"]
assert typing.get_args(CameraName) == keys.CAMERAS and typing.get_args(TaskName) == keys.ALL_TASKS

METHODS = ("admitdiff", "dp", "cp")
SAMPLERS = ("teacher", "student", "ddpm")
FORCE_OBS = ("auto", "wrench", "force", "none")

# Prediction heads and the action slice each one writes (keys.py is the one place the layout lives).
# Heads are concatenated in this order; their slices tile [0, D) contiguously (checked below).
HEAD_SLICES: dict[str, slice] = {
    "pose": keys.ACTION_POSE,        # position 3 + rotation6d 6
    "fingers": keys.ACTION_FINGERS,  # 16 LEAP joint targets
    "force": keys.ACTION_FORCE,      # desired contact force F_d, 3
}
_start = 0
for _name, _sl in HEAD_SLICES.items():
    assert _sl.start == _start, f"head {_name} slice {_sl} does not continue at {_start}"
    _start = _sl.stop
assert _start == keys.ACTION_DIM

# Per-step proprioception dims (obs keys -> trailing shape).
PROPRIO_DIMS = {keys.EE_POS: 3, keys.EE_ROT6D: 6, keys.FINGERS: keys.FINGER_DIM}
WRENCH_DIM = 6


def _check_pos_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


def _check_pos_float(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _check_choice(name: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


@dataclass
class EncoderConfig:
    """Observation encoders: one GroupNorm ResNet per camera + a 3-layer MLP for the low-dim obs.

    Args:
        image_shape: stored camera image (C, H, W), uint8.
        crop_shape: (h, w) of the random crop in training (Diffusion Policy's augmentation), center crop in eval.
        widths, blocks: channels and BasicBlocks per ResNet stage; (64, 128, 256, 512) x (2, 2, 2, 2) is the
            paper's ResNet-18 (the default and the ``full`` preset). The CPU presets use a narrower one
            (``admitdiff.presets.VISION_CPU_ENCODER``, chosen by ``tools/bench_train.py --sections encoders``).
        pool: ``avg`` (global average pooling, widths[-1] features) or ``spatial_softmax`` (Diffusion Policy's
            keypoint head: ``num_keypoints`` (x, y) expectations, then a linear layer to ``image_feature_dim``).
        lowdim_hidden_dim, lowdim_feature_dim: the low-dim MLP's hidden and output widths.
        channels_per_group: GroupNorm(C // g, C) replaces BatchNorm2d(C).
    """

    image_shape: tuple[int, int, int] = (3, 96, 96)
    crop_shape: tuple[int, int] = (84, 84)
    widths: tuple[int, ...] = (64, 128, 256, 512)
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    pool: Literal["avg", "spatial_softmax"] = "spatial_softmax"
    num_keypoints: int = 32
    image_feature_dim: int = 64
    lowdim_hidden_dim: int = 256
    lowdim_feature_dim: int = 128
    channels_per_group: int = 16

    def __post_init__(self) -> None:
        self.image_shape = tuple(self.image_shape)
        self.crop_shape = tuple(self.crop_shape)
        self.widths, self.blocks = tuple(self.widths), tuple(self.blocks)
        if len(self.image_shape) != 3:
            raise ValueError(f"encoder.image_shape must be (C, H, W), got {self.image_shape}")
        for i, v in enumerate(self.image_shape):
            _check_pos_int(f"encoder.image_shape[{i}]", v)
        if len(self.crop_shape) != 2:
            raise ValueError(f"encoder.crop_shape must be (h, w), got {self.crop_shape}")
        for i, (c, full) in enumerate(zip(self.crop_shape, self.image_shape[1:])):
            _check_pos_int(f"encoder.crop_shape[{i}]", c)
            if c > full:
                raise ValueError(f"encoder.crop_shape[{i}]={c} exceeds image_shape[{i + 1}]={full}")
        if not self.widths or len(self.widths) != len(self.blocks):
            raise ValueError(f"encoder.widths and encoder.blocks must be non-empty and of one length, got "
                             f"{list(self.widths)} and {list(self.blocks)}")
        for name in ("widths", "blocks"):
            for i, v in enumerate(getattr(self, name)):
                _check_pos_int(f"encoder.{name}[{i}]", v)
        _check_choice("encoder.pool", self.pool, ("avg", "spatial_softmax"))
        for name in ("num_keypoints", "image_feature_dim", "lowdim_hidden_dim", "lowdim_feature_dim",
                     "channels_per_group"):
            _check_pos_int(f"encoder.{name}", getattr(self, name))


@dataclass
class UNetConfig:
    """Conditional 1-D U-Net (Diffusion Policy) + the paper's multi-level fusion and prediction heads."""

    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    time_embed_dim: int = 128
    multi_level_fusion: bool = True     # fuse every up-sampling level's features (paper, Policy Design)
    fusion: Literal["sum", "concat"] = "sum"
    multi_head: bool = True             # one 4-conv head per action group (pose, fingers, force)
    full_res_skip: bool = True          # feed the first level's features back at full length (see unet1d)
    # how the up path doubles the length: "transpose" = Diffusion Policy's ConvTranspose1d(4, stride 2), which
    # can leave a period-2 (checkerboard) pattern in the output (Odena et al. 2016); "nearest" = nearest-neighbour
    # repeat then Conv1d(3), which cannot (issue 23: the drawer chunks' zigzag)
    upsample: Literal["transpose", "nearest"] = "transpose"

    def __post_init__(self) -> None:
        self.down_dims = tuple(self.down_dims)
        if len(self.down_dims) < 1:
            raise ValueError("unet.down_dims must list at least one channel count")
        _check_pos_int("unet.n_groups", self.n_groups)
        for i, d in enumerate(self.down_dims):
            _check_pos_int(f"unet.down_dims[{i}]", d)
            if d % self.n_groups:
                raise ValueError(f"unet.down_dims[{i}]={d} must be divisible by unet.n_groups={self.n_groups}")
        _check_pos_int("unet.kernel_size", self.kernel_size)
        if self.kernel_size % 2 == 0:
            raise ValueError(f"unet.kernel_size must be odd (same-length padding), got {self.kernel_size}")
        _check_pos_int("unet.time_embed_dim", self.time_embed_dim)
        if self.time_embed_dim % 2:
            raise ValueError(f"unet.time_embed_dim must be even (sin|cos), got {self.time_embed_dim}")
        _check_choice("unet.fusion", self.fusion, ("sum", "concat"))
        _check_choice("unet.upsample", self.upsample, ("transpose", "nearest"))


@dataclass
class EDMConfig:
    """EDM (Karras et al. 2022) schedule, preconditioning, training noise and Heun sampler settings."""

    sigma_min: float = 0.002
    sigma_max: float = 80.0
    sigma_data: float = 0.5
    rho: float = 7.0
    p_mean: float = -1.2                 # ln(sigma) ~ N(P_mean, P_std^2) in training (EDM Table 1)
    p_std: float = 1.2
    num_steps: int = 100                 # Heun steps at inference (paper: 100 denoising steps)
    loss_weighting: Literal["edm", "none"] = "edm"  # see models/edm.py: EDM's lambda(sigma); none = unweighted
    huber_c: float = 0.005               # pseudo-Huber c = huber_c * sqrt(D_head) (paper Eq. L_DSM)
    # score matching's metric (teacher's L_DSM, student's L_DSM): "pseudo_huber" (the paper's rho with
    # c = huber_c sqrt(D_head)) or "l2" (EDM; unbiased for the posterior mean, the default from 2ab3a76 until
    # 40089ce). Chosen on the five tasks' development seeds (docs/results.md, "The score-matching loss"): the
    # pseudo-Huber teachers succeed as often or more (insertion 7 vs 0 of 20, wipe 15 vs 13, drawer 20 vs 20, door
    # 15 vs 18, draw 0 vs 0) at a median peak force no higher on any task
    score_metric: Literal["l2", "pseudo_huber"] = "pseudo_huber"

    def __post_init__(self) -> None:
        for name in ("sigma_min", "sigma_max", "sigma_data", "rho", "p_std", "huber_c"):
            _check_pos_float(f"edm.{name}", getattr(self, name))
        if not self.sigma_min < self.sigma_max:
            raise ValueError(f"edm.sigma_min={self.sigma_min} must be < edm.sigma_max={self.sigma_max}")
        if not math.isfinite(self.p_mean):
            raise ValueError(f"edm.p_mean must be finite, got {self.p_mean}")
        _check_pos_int("edm.num_steps", self.num_steps)
        _check_choice("edm.loss_weighting", self.loss_weighting, ("edm", "none"))
        _check_choice("edm.score_metric", self.score_metric, ("l2", "pseudo_huber"))


@dataclass
class CTMConfig:
    """Consistency Trajectory Model distillation (Kim et al. 2023) as in Consistency Policy (Prasad et al. 2024)."""

    num_bins: int = 18                  # discretized Karras schedule the times s <= u < v are drawn from
    ode_steps_max: int = 4              # at most this many teacher Heun steps from v to u
    k_ctm: float = 1.0                  # L_cons = k0 L_CTM + k1 L_DSM
    k_dsm: float = 1.0
    # weighting inside the student's L_DSM: "none" (the paper's L_DSM, same scale as L_CTM) or "edm"
    # (lambda(sigma), as the teacher): lambda(sigma) makes L_DSM ~10x L_CTM and stalls the long jumps
    dsm_weighting: Literal["edm", "none"] = "none"
    target_decay: float = 0.95          # EMA decay of the CTM target network (0 = stop-grad copy of the student)
    sample_sigmas: tuple[float, ...] = ()  # intermediate sigmas for multi-step (chained) sampling, descending
    gamma: float = 0.0                  # CTM gamma-sampling: 0 deterministic jumps, 1 = jump to 0 and re-noise

    def __post_init__(self) -> None:
        self.sample_sigmas = tuple(float(s) for s in self.sample_sigmas)
        _check_pos_int("ctm.num_bins", self.num_bins)
        if self.num_bins < 2:
            raise ValueError(f"ctm.num_bins must be >= 2, got {self.num_bins}")
        _check_pos_int("ctm.ode_steps_max", self.ode_steps_max)
        for name in ("k_ctm", "k_dsm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ctm.{name} must be a finite number >= 0, got {v!r}")
        _check_choice("ctm.dsm_weighting", self.dsm_weighting, ("edm", "none"))
        if self.k_ctm == 0 and self.k_dsm == 0:
            raise ValueError("ctm.k_ctm and ctm.k_dsm are both 0: the student would train nothing")
        if not 0.0 <= self.target_decay < 1.0:
            raise ValueError(f"ctm.target_decay must be in [0, 1), got {self.target_decay}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"ctm.gamma must be in [0, 1], got {self.gamma}")
        if any(s <= 0 for s in self.sample_sigmas) or list(self.sample_sigmas) != sorted(self.sample_sigmas, reverse=True):
            raise ValueError(f"ctm.sample_sigmas must be positive and descending, got {self.sample_sigmas}")


DDPM_INFERENCE = ("ancestral", "ddim")   # the samplers of a trained eps network (models.ddpm.sample_ddpm)


@dataclass
class DDPMConfig:
    """DDPM (Ho et al. 2020) baseline as Diffusion Policy: squared-cosine betas, epsilon prediction."""

    num_train_steps: int = 100
    num_inference_steps: int = 100
    max_beta: float = 0.999
    inference: str = "ancestral"   # "ancestral" (DDPM) or "ddim" (deterministic with eta 0; e.g. 16 steps)
    eta: float = 0.0               # DDIM's noise scale: 0 deterministic, 1 = DDPM's ancestral variance

    def __post_init__(self) -> None:
        if self.inference not in DDPM_INFERENCE:
            raise ValueError(f"ddpm.inference must be one of {list(DDPM_INFERENCE)}, got {self.inference!r}")
        if not 0.0 <= self.eta <= 1.0:
            raise ValueError(f"ddpm.eta must be in [0, 1], got {self.eta}")
        _check_pos_int("ddpm.num_train_steps", self.num_train_steps)
        _check_pos_int("ddpm.num_inference_steps", self.num_inference_steps)
        if self.num_inference_steps > self.num_train_steps:
            raise ValueError(f"ddpm.num_inference_steps={self.num_inference_steps} exceeds "
                             f"ddpm.num_train_steps={self.num_train_steps}")
        if not 0 < self.max_beta < 1:
            raise ValueError(f"ddpm.max_beta must be in (0, 1), got {self.max_beta}")


@dataclass
class PolicyConfig:
    """Everything needed to build and run a policy. Horizons follow Diffusion Policy: the window holds
    ``pred_horizon`` action steps starting at the first of the ``obs_horizon`` observation steps, and the
    executed actions are ``[obs_horizon - 1, obs_horizon - 1 + action_horizon)`` of the chunk."""

    method: Literal["admitdiff", "dp", "cp"] = "admitdiff"
    sampler: Literal["teacher", "student", "ddpm"] | None = None   # None: teacher (admitdiff, cp) / ddpm (dp)
    task: TaskName | None = None
    cameras: tuple[CameraName, ...] = ("global", "palm")          # () = low-dimensional mode
    force_obs: Literal["auto", "wrench", "force", "none"] = "auto"  # auto: wrench (admitdiff) / none (dp, cp)
    # clamp the NORMALIZED force observation to [-c, c] (1.0 = the demonstrations' min / max; None = off): a
    # contact force beyond any in the data reads as the largest one seen, instead of an input far outside the
    # training support (docs/architecture.md, "Force observation range")
    force_obs_clip: float | None = 1.0
    object_state_dim: int = 0                                      # > 0 adds keys.OBJECT_STATE to the obs
    obs_horizon: int = 2
    pred_horizon: int = 16
    action_horizon: int = 8
    clip_sample: bool = True            # clamp normalized samples to [-1, 1] (the min-max range)
    head_loss_weights: dict[str, float] = field(
        default_factory=lambda: {"pose": 1.0, "fingers": 1.0, "force": 1.0})
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    unet: UNetConfig = field(default_factory=UNetConfig)
    edm: EDMConfig = field(default_factory=EDMConfig)
    ctm: CTMConfig = field(default_factory=CTMConfig)
    ddpm: DDPMConfig = field(default_factory=DDPMConfig)

    def __post_init__(self) -> None:
        # jsonargparse / JSON may hand over plain dicts for the nested configs
        for name, cls in (("encoder", EncoderConfig), ("unet", UNetConfig), ("edm", EDMConfig),
                          ("ctm", CTMConfig), ("ddpm", DDPMConfig)):
            value = getattr(self, name)
            if isinstance(value, Mapping):
                setattr(self, name, from_dict(cls, value, prefix=f"{name}."))
            elif not isinstance(value, cls):
                raise TypeError(f"{name} must be a {cls.__name__} or a mapping, got {type(value).__name__}")
        _check_choice("method", self.method, METHODS)
        if self.sampler is None:
            self.sampler = "ddpm" if self.method == "dp" else "teacher"
        _check_choice("sampler", self.sampler, SAMPLERS)
        if (self.method == "dp") != (self.sampler == "ddpm"):
            raise ValueError(f"sampler={self.sampler!r} does not fit method={self.method!r}: dp uses 'ddpm', "
                             "admitdiff and cp use 'teacher' or 'student'")
        if self.task is not None:
            _check_choice("task", self.task, keys.ALL_TASKS)
        self.cameras = tuple(self.cameras)
        for cam in self.cameras:
            _check_choice("cameras[]", cam, keys.CAMERAS)
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras lists a camera twice: {self.cameras}")
        _check_choice("force_obs", self.force_obs, FORCE_OBS)
        if self.force_obs == "auto":
            self.force_obs = "wrench" if self.method == "admitdiff" else "none"
        if self.method != "admitdiff" and self.force_obs != "none":
            raise ValueError(f"force_obs={self.force_obs!r}: the baselines ({self.method}) observe no force; "
                             "use 'none' or 'auto'")
        if self.force_obs_clip is not None:
            _check_pos_float("force_obs_clip", self.force_obs_clip)
            self.force_obs_clip = float(self.force_obs_clip)
        if isinstance(self.object_state_dim, bool) or not isinstance(self.object_state_dim, int) \
                or self.object_state_dim < 0:
            raise ValueError(f"object_state_dim must be an int >= 0, got {self.object_state_dim!r}")
        for name in ("obs_horizon", "pred_horizon", "action_horizon"):
            _check_pos_int(name, getattr(self, name))
        if self.obs_horizon - 1 + self.action_horizon > self.pred_horizon:
            raise ValueError(
                f"horizons inconsistent: obs_horizon - 1 + action_horizon = "
                f"{self.obs_horizon - 1 + self.action_horizon} must be <= pred_horizon = {self.pred_horizon}")
        levels = len(self.unet.down_dims) - 1
        if self.pred_horizon % (2 ** levels):
            raise ValueError(f"pred_horizon={self.pred_horizon} must be divisible by 2**(len(unet.down_dims)-1)="
                             f"{2 ** levels} (the U-Net halves the length at each down level)")
        weights = dict(self.head_loss_weights)
        unknown = set(weights) - set(HEAD_SLICES)
        if unknown:
            raise ValueError(f"head_loss_weights has unknown heads {sorted(unknown)}; heads are {list(HEAD_SLICES)}")
        for name in self.head_names:
            w = weights.setdefault(name, 1.0)
            if not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
                raise ValueError(f"head_loss_weights[{name!r}] must be a finite number >= 0, got {w!r}")
        self.head_loss_weights = {k: float(v) for k, v in weights.items()}

    # ---- derived ------------------------------------------------------------------------------------
    @property
    def predicts_force(self) -> bool:
        return self.method == "admitdiff"

    @property
    def action_dim(self) -> int:
        """D of the network's action: 28 with the force slice, 25 for the baselines."""
        return keys.ACTION_DIM if self.predicts_force else keys.ACTION_DIM_NO_FORCE

    @property
    def head_names(self) -> tuple[str, ...]:
        """Loss groups (and, with ``unet.multi_head``, network heads) in action-layout order."""
        return tuple(n for n, sl in HEAD_SLICES.items() if sl.stop <= self.action_dim)

    @property
    def head_slices(self) -> dict[str, slice]:
        return {n: HEAD_SLICES[n] for n in self.head_names}

    @property
    def force_dim(self) -> int:
        return {"wrench": WRENCH_DIM, "force": 3, "none": 0}[self.force_obs]

    @property
    def camera_keys(self) -> tuple[str, ...]:
        return tuple(keys.CAMERA_KEYS[c] for c in self.cameras)

    @property
    def lowdim_dims(self) -> dict[str, int]:
        """Low-dimensional obs keys -> feature dims the encoder consumes (after slicing the wrench)."""
        dims = dict(PROPRIO_DIMS)
        if self.force_dim:
            dims[keys.WRENCH] = self.force_dim
        if self.object_state_dim:
            dims[keys.OBJECT_STATE] = self.object_state_dim
        return dims

    def obs_spec(self) -> dict[str, tuple[int, ...]]:
        """Per-step observation keys and the trailing shapes the policy expects from the env/store."""
        spec: dict[str, tuple[int, ...]] = {k: tuple(self.encoder.image_shape) for k in self.camera_keys}
        for k, d in self.lowdim_dims.items():
            spec[k] = (WRENCH_DIM,) if k == keys.WRENCH else (d,)   # the store holds the full wrench
        return spec

    def image_channels(self) -> dict[str, int]:
        """Camera keys -> channels C: the keys whose channel mean / std the image encoders take from the stats."""
        return {k: self.encoder.image_shape[0] for k in self.camera_keys}

    def normalized_dims(self) -> dict[str, int]:
        """Keys min-max normalized to [-1, 1]: the action and every low-dimensional observation."""
        return {keys.ACTION: self.action_dim, **self.lowdim_dims}

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "PolicyConfig":
        return from_dict(cls, data)


# ---- plain-type round trip (JSON export, checkpoints loaded with weights_only=True) -------------------
def to_dict(obj: Any) -> Any:
    """Dataclasses -> dicts, tuples -> lists, recursively (JSON-safe)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def from_dict(cls: type, data: Mapping[str, Any], prefix: str = "") -> Any:
    """Build dataclass ``cls`` from a plain mapping; an unknown key raises naming it and the known fields."""
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise TypeError(f"{prefix or cls.__name__} must be a mapping, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {sorted(prefix + u for u in unknown)}; "
                         f"known: {sorted(names)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        hint = hints.get(name)
        if dataclasses.is_dataclass(hint) and isinstance(value, Mapping):
            value = from_dict(hint, value, prefix=f"{prefix}{name}.")
        elif _is_tuple_hint(hint) and isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def _is_tuple_hint(hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if origin is tuple:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_is_tuple_hint(a) for a in typing.get_args(hint))
    return False
