"""Thin LightningModules around the policy facade: EDM teacher, CTM student (distillation), DDPM baseline.

Names of the networks inside a module (and so in its checkpoint's state_dict):
    TeacherModule   teacher, teacher_ema
    StudentModule   teacher (frozen, loaded from ``teacher_path``), student, student_ema, student_target
                    (the CTM target network: EMA of the student with ``ctm.target_decay``, stop-grad)
    DDPMModule      policy, policy_ema
The ``*_ema`` copy (Diffusion Policy's EMA schedule, ``training.ema``) is what is validated and exported.

Logged: train/loss and one term per head (train/pose, train/fingers, train/force; the student logs
train/ctm, train/dsm and train/ctm_<head>, train/dsm_<head>), train/lr, train/samples_per_s; on validation
windows val/loss..., val/action_mse and val/action_mse_<head> (sampled chunk vs ground truth, SI units,
padded steps excluded).

Checkpoints hold only plain types (hyper-parameters as dicts, tensors), so ``torch.load(weights_only=True)``
reads them; the normalizer ranges are buffers in the state_dict and the store's stats are saved under
``checkpoint["admitdiff_stats"]``, the fit's world size under ``checkpoint["admitdiff_world_size"]`` (a fit resumes
only with the same, ``training.distributed``).

Training randomness (crops, noise levels, noise, CTM times) comes from a generator seeded per optimizer step from the
run's seed (:meth:`PolicyModule.step_generator`), drawn for the global batch of all DDP ranks and sliced
(``models.rng.GlobalBatchRNG``): a fit on N ranks of batch B equals one process of batch N x B up to float reduction
order, and a resumed fit draws the noise the uninterrupted one would have. The loss is a mean over the rank's batch,
so DDP's gradient average is the global batch mean; the EMA and the student's target network are updated after
each optimizer step from the (identical) online weights on every rank, so they stay identical without communication.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Mapping

import lightning as L
import torch
from torch import Tensor

from admitdiff import keys
from admitdiff.models.config import CTMConfig, PolicyConfig, from_dict, to_dict
from admitdiff.models.normalizer import MinMaxNormalizer
from admitdiff.models.policy import AdmitDiffPolicy
from admitdiff.models import rng
from admitdiff.models.rng import GlobalBatchRNG
from admitdiff.training import distributed
from admitdiff.training.ema import EMA, frozen_copy
from admitdiff.training.export import export_policy, load_export_stats, load_policy, read_export_config
from admitdiff.models.ctm import ema_update_

STATS_CKPT_KEY = "admitdiff_stats"


@dataclass
class OptimConfig:
    """AdamW + linear warmup + cosine decay (Diffusion Policy's recipe), and the EMA schedule."""

    lr: float = 1e-4
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 500
    min_lr_ratio: float = 0.0
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999

    def __post_init__(self) -> None:
        self.betas = tuple(self.betas)
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"optim.lr must be a positive finite number, got {self.lr}")
        if self.weight_decay < 0:
            raise ValueError(f"optim.weight_decay must be >= 0, got {self.weight_decay}")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ValueError(f"optim.betas must be two numbers in [0, 1), got {self.betas}")
        if self.warmup_steps < 0:
            raise ValueError(f"optim.warmup_steps must be >= 0, got {self.warmup_steps}")
        if not 0 <= self.min_lr_ratio <= 1:
            raise ValueError(f"optim.min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")
        EMA(power=self.ema_power, max_decay=self.ema_max_decay)  # validates


class WarmupCosine:
    """lr factor: linear warmup over ``warmup`` steps, then cosine from 1 to ``min_ratio`` at ``total``.
    A class (not a lambda) so the scheduler's state_dict stays plain data."""

    def __init__(self, warmup: int, total: int, min_ratio: float = 0.0) -> None:
        self.warmup, self.total, self.min_ratio = int(warmup), max(int(total), 1), float(min_ratio)

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return (step + 1) / self.warmup
        progress = min(1.0, (step - self.warmup) / max(1, self.total - self.warmup))
        return self.min_ratio + (1 - self.min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def _as(cls: type, value: Any, default: Any = None) -> Any:
    if value is None:
        return default if default is not None else cls()
    return from_dict(cls, value) if isinstance(value, Mapping) else value


class PolicyModule(L.LightningModule):
    """Shared training logic. Subclasses set ``online_name`` / ``ema_name`` and build the networks."""

    online_name = "policy"
    ema_name = "policy_ema"

    def _init_common(self, optim: OptimConfig | Mapping | None, val_sample_batches: int,
                     val_num_steps: int | None) -> None:
        self.optim_config: OptimConfig = _as(OptimConfig, optim)
        if val_sample_batches < 0:
            raise ValueError(f"val_sample_batches must be >= 0, got {val_sample_batches}")
        self.val_sample_batches = int(val_sample_batches)
        self.val_num_steps = val_num_steps
        self.ema = EMA(power=self.optim_config.ema_power, max_decay=self.optim_config.ema_max_decay)
        self._stats: dict[str, Tensor] | None = None
        self._t_batch: float | None = None
        self.start_step: int | None = None   # the optimizer step the last fit started at (see on_train_start)
        self._seed: int | None = None        # the run's seed, the same on every rank (on_fit_start)

    def _save_plain_hparams(self, **init_args: Any) -> None:
        """Hyper-parameters = the init args as plain data (no dataclass instances: checkpoints must load with
        weights_only=True) + ``_class_path``, the form LightningCLI reads back for ``--ckpt_path``."""
        self.save_hyperparameters({"_class_path": f"{type(self).__module__}.{type(self).__qualname__}",
                                   **init_args})

    @property
    def online(self) -> AdmitDiffPolicy:
        return getattr(self, self.online_name)

    @property
    def ema_policy(self) -> AdmitDiffPolicy:
        return getattr(self, self.ema_name)

    @property
    def policy_config(self) -> PolicyConfig:
        return self.online.config

    # ---- data / stats --------------------------------------------------------------------------------
    def fit_stats(self, stats: Mapping[str, Tensor]) -> None:
        """Fit the normalizers (online and EMA) from the store's stats; kept for export."""
        self.online.set_stats(stats)
        self.ema_policy.set_stats(stats)
        self._stats = {k: torch.as_tensor(v).detach().cpu().clone() for k, v in stats.items()}

    def setup(self, stage: str) -> None:
        dm = self._trainer.datamodule if self._trainer is not None else None
        if dm is None:
            return
        cfg = self.policy_config   # the DataModule took its obs keys and horizons from it (its setup runs first)
        task = getattr(dm, "task", None)
        if cfg.task is not None and task is not None and task != cfg.task:
            raise ValueError(f"the data store at {getattr(dm, 'data_root', '?')} holds task {task!r}, "
                             f"the policy is configured for task {cfg.task!r}")
        if getattr(dm, "stats", None) is not None:
            self.fit_stats(dm.stats)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if self._stats is not None:
            checkpoint[STATS_CKPT_KEY] = self._stats
        if self._trainer is not None:
            checkpoint[distributed.WORLD_SIZE_CKPT_KEY] = int(self.trainer.world_size)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if STATS_CKPT_KEY in checkpoint:
            self._stats = dict(checkpoint[STATS_CKPT_KEY])
        trainer = self._trainer
        if trainer is not None and trainer.state.fn == "fit":   # a resumed fit (the CLI checks before launching)
            distributed.check_world_size(checkpoint.get(distributed.WORLD_SIZE_CKPT_KEY), trainer.world_size,
                                         f"the checkpoint {trainer.ckpt_path}")

    def export(self, out_dir: str | Path) -> Path:
        """Export the EMA policy (safetensors + JSON, see ``training.export``), with :meth:`training_record`."""
        if self._stats is None:
            raise RuntimeError("export: no stats known (fit_stats was never called)")
        return export_policy(self.ema_policy, self._stats, out_dir, training=self.training_record())

    def training_record(self) -> dict[str, Any]:
        """What made the weights, for the export's ``config.json`` ``training`` entry (and so every evaluation's
        meta.json): the optimizer steps taken."""
        return {"steps": int(self.global_step)}

    # ---- optimization --------------------------------------------------------------------------------
    def configure_optimizers(self):
        o = self.optim_config
        params = [p for p in self.online.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(params, lr=o.lr, betas=o.betas, weight_decay=o.weight_decay)
        total = self.trainer.estimated_stepping_batches if self._trainer is not None else 1
        if not math.isfinite(total):
            raise ValueError("set trainer.max_steps or trainer.max_epochs: the cosine schedule needs a length")
        sched = torch.optim.lr_scheduler.LambdaLR(opt, WarmupCosine(o.warmup_steps, int(total), o.min_lr_ratio))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def compute_losses(self, policy: AdmitDiffPolicy, batch: Mapping[str, Tensor],
                       generator: rng.Generator = None) -> dict[str, Tensor]:
        return policy.compute_loss(batch, generator)

    def on_fit_start(self) -> None:
        self._seed = distributed.shared_seed(self.trainer)

    def step_generator(self, batch_idx: int) -> GlobalBatchRNG:
        """Batch ``batch_idx``'s training randomness: a generator seeded from the run's seed, the optimizer step and
        the micro-batch within a gradient accumulation (the same on every rank, and after a resume), drawing for
        the global batch, this rank's slice (``models.rng``; module docstring)."""
        trainer = self.trainer
        if self._seed is None:
            self._seed = distributed.shared_seed(trainer)
        rank, world = distributed.rank_and_world(trainer)
        micro = batch_idx % max(1, int(trainer.accumulate_grad_batches))
        seed = rng.mix_seed(self._seed, self.global_step, micro)
        return GlobalBatchRNG(torch.Generator(device=self.device).manual_seed(seed), rank, world)

    def training_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        out = self.compute_losses(self.online, batch, self.step_generator(batch_idx))
        bs = batch[keys.ACTION].shape[0]
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=bs)
        self.log_dict({f"train/{k}": v.detach() for k, v in out.items() if k != "loss"}, batch_size=bs)
        self.log("train/lr", self.trainer.optimizers[0].param_groups[0]["lr"], batch_size=bs)
        return out["loss"]

    def on_train_start(self) -> None:
        # a fit resumed from a checkpoint starts at the checkpoint's step, not 0 (tests/test_resume.py reads it)
        self.start_step = int(self.global_step)

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        self._t_batch = time.perf_counter()

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        # after the optimizer step, from the all-reduced online weights: the EMA is the same on every DDP rank
        self.ema.update(self.ema_policy, self.online, self.global_step)
        if self._t_batch is not None:
            dt = time.perf_counter() - self._t_batch
            bs = batch[keys.ACTION].shape[0]
            self.log("train/samples_per_s", bs / max(dt, 1e-9), batch_size=bs)

    def train(self, mode: bool = True):
        super().train(mode)
        self.ema_policy.eval()   # EMA / frozen networks never random-crop
        return self

    # ---- evaluation ----------------------------------------------------------------------------------
    def _eval_step(self, batch: Mapping[str, Tensor], batch_idx: int, prefix: str) -> None:
        gen = torch.Generator(device=self.device).manual_seed(1000 + batch_idx)  # same noise every epoch
        policy = self.ema_policy
        out = self.compute_losses(policy, batch, gen)
        bs = batch[keys.ACTION].shape[0]
        self.log_dict({f"{prefix}/{k}": v for k, v in out.items()}, batch_size=bs, sync_dist=True)
        if batch_idx < self.val_sample_batches:
            pred = policy.predict_chunk(batch, gen, self.val_num_steps)          # (B, Tp, 28)
            gt = batch[keys.ACTION].to(pred.dtype)
            mask = batch[keys.PAD_MASK].to(pred.dtype) if keys.PAD_MASK in batch.keys() \
                else torch.ones(gt.shape[:2], dtype=pred.dtype, device=pred.device)
            errs = {}
            total_se, total_n = 0.0, 0.0
            for name, sl in policy.config.head_slices.items():
                se = ((pred[..., sl] - gt[..., sl]) ** 2 * mask[..., None]).sum()
                n = mask.sum() * (sl.stop - sl.start)
                errs[f"{prefix}/action_mse_{name}"] = se / n.clamp_min(1)
                total_se, total_n = total_se + se, total_n + n
            errs[f"{prefix}/action_mse"] = total_se / total_n.clamp_min(1)
            self.log_dict(errs, batch_size=bs, sync_dist=True)

    def validation_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "val")

    def test_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "test")


class TeacherModule(PolicyModule):
    """EDM teacher (AdmitDiff, or the Consistency Policy baseline with ``policy.method: cp``)."""

    online_name = "teacher"
    ema_name = "teacher_ema"

    def __init__(self, policy: PolicyConfig, optim: OptimConfig | None = None, val_sample_batches: int = 1,
                 val_num_steps: int | None = None) -> None:
        super().__init__()
        policy = _as(PolicyConfig, policy)
        if policy.sampler != "teacher":
            raise ValueError(f"TeacherModule trains an EDM teacher: policy.sampler must be 'teacher' "
                             f"(method admitdiff or cp), got method={policy.method!r} sampler={policy.sampler!r}")
        self._init_common(optim, val_sample_batches, val_num_steps)
        self.teacher = AdmitDiffPolicy(policy)
        self.teacher_ema = frozen_copy(self.teacher)
        self._save_plain_hparams(policy=policy.to_dict(), optim=to_dict(self.optim_config),
                                 val_sample_batches=val_sample_batches, val_num_steps=val_num_steps)


class DDPMModule(PolicyModule):
    """Diffusion Policy baseline (DDPM, 100 steps)."""

    online_name = "policy"
    ema_name = "policy_ema"

    def __init__(self, policy: PolicyConfig, optim: OptimConfig | None = None, val_sample_batches: int = 1,
                 val_num_steps: int | None = None) -> None:
        super().__init__()
        policy = _as(PolicyConfig, policy)
        if policy.method != "dp":
            raise ValueError(f"DDPMModule trains the Diffusion Policy baseline: policy.method must be 'dp', "
                             f"got {policy.method!r}")
        self._init_common(optim, val_sample_batches, val_num_steps)
        self.policy = AdmitDiffPolicy(policy)
        self.policy_ema = frozen_copy(self.policy)
        self._save_plain_hparams(policy=policy.to_dict(), optim=to_dict(self.optim_config),
                                 val_sample_batches=val_sample_batches, val_num_steps=val_num_steps)


def load_teacher(path: str | Path, weights: str = "ema") -> tuple[AdmitDiffPolicy, dict[str, Tensor] | None]:
    """An EDM teacher from an export directory (safetensors + JSON) or a TeacherModule ``.ckpt``
    (read with ``torch.load(weights_only=True)``; ``weights`` picks ``teacher_ema`` or ``teacher``)."""
    path = Path(path)
    if path.is_dir():
        policy = load_policy(path)
        stats = load_export_stats(path)
    elif path.is_file():
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        hp = ckpt.get("hyper_parameters", {})
        if "policy" not in hp:
            raise ValueError(f"{path}: not a TeacherModule checkpoint (hyper_parameters lack 'policy')")
        policy = AdmitDiffPolicy(PolicyConfig.from_dict(hp["policy"]))
        prefix = {"ema": "teacher_ema.", "online": "teacher."}[weights]
        state = {k[len(prefix):]: v for k, v in ckpt["state_dict"].items() if k.startswith(prefix)}
        if not state:
            raise ValueError(f"{path}: no '{prefix}*' weights in the checkpoint's state_dict")
        policy.load_state_dict(state, strict=True)
        stats = ckpt.get(STATS_CKPT_KEY)
    else:
        raise FileNotFoundError(f"teacher_path {str(path)!r} is neither an export directory nor a checkpoint file")
    if policy.config.sampler != "teacher":
        raise ValueError(f"{path}: expected an EDM teacher, got sampler {policy.config.sampler!r}")
    return policy, stats


def teacher_steps(path: str | Path) -> int | None:
    """The optimizer steps that made a teacher: its checkpoint's ``global_step``, or its export's ``training``
    record; None for an export written before exports recorded it."""
    path = Path(path)
    if path.is_file():
        return int(torch.load(path, map_location="cpu", weights_only=True).get("global_step", 0))
    steps = read_export_config(path).get("training", {}).get("steps")
    return int(steps) if steps is not None else None


class StudentModule(PolicyModule):
    """CTM student distilled from a frozen EDM teacher (paper, Policy Training; Consistency Policy).

    ``teacher_path``: the teacher's export directory or TeacherModule checkpoint. The student takes the
    teacher's policy config (with ``sampler: student`` and ``ctm``) and weights, incl. the normalizer."""

    online_name = "student"
    ema_name = "student_ema"

    def __init__(self, teacher_path: str, ctm: CTMConfig | None = None,
                 teacher_weights: Literal["ema", "online"] = "ema", optim: OptimConfig | None = None,
                 val_sample_batches: int = 1) -> None:
        super().__init__()
        if teacher_weights not in ("ema", "online"):
            raise ValueError(f"teacher_weights must be 'ema' or 'online', got {teacher_weights!r}")
        teacher, stats = load_teacher(teacher_path, teacher_weights)
        ctm = _as(CTMConfig, ctm, teacher.config.ctm)
        self._init_common(optim, val_sample_batches, None)
        self.teacher = frozen_copy(teacher)
        self.student = AdmitDiffPolicy.student_from_teacher(teacher, ctm)
        self.student_ema = frozen_copy(self.student)
        self.student_target = frozen_copy(self.student)
        if stats is not None:
            self._stats = dict(stats)
        self._teacher_record = {"teacher": str(teacher_path), "teacher_steps": teacher_steps(teacher_path)}
        self._save_plain_hparams(teacher_path=str(teacher_path), ctm=to_dict(ctm), teacher_weights=teacher_weights,
                                 optim=to_dict(self.optim_config), val_sample_batches=val_sample_batches)

    def training_record(self) -> dict[str, Any]:
        """The distillation steps, plus the teacher it distilled (path, and the steps that trained it)."""
        return {**super().training_record(), **self._teacher_record}

    def fit_stats(self, stats: Mapping[str, Tensor]) -> None:
        """The student keeps the teacher's normalizer; data stats that disagree with it are refused."""
        ref = MinMaxNormalizer.from_stats(stats, self.policy_config.normalized_dims())
        mine = self.teacher.normalizer.state_dict()
        for name, value in ref.state_dict().items():
            if not torch.allclose(value, mine[name].to(value.dtype), rtol=1e-5, atol=1e-7):
                raise ValueError(f"data stats disagree with the teacher's normalizer at {name}: "
                                 f"{value.tolist()} vs {mine[name].tolist()} (distill on the teacher's data)")
        for p in (self.student, self.student_ema, self.student_target):
            p.normalizer.load_state_dict(self.teacher.normalizer.state_dict())
        self._stats = {k: torch.as_tensor(v).detach().cpu().clone() for k, v in stats.items()}

    def compute_losses(self, policy: AdmitDiffPolicy, batch: Mapping[str, Tensor],
                       generator: rng.Generator = None) -> dict[str, Tensor]:
        return policy.distillation_loss(batch, self.teacher, self.student_target, generator)

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        # the CTM target network, like the EMA, follows the all-reduced student: identical on every DDP rank
        ema_update_(self.student_target, self.student, self.policy_config.ctm.target_decay)
        super().on_train_batch_end(outputs, batch, batch_idx)

    def train(self, mode: bool = True):
        super().train(mode)
        self.teacher.eval()
        self.student_target.eval()
        return self
