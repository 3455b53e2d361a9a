"""The policy facade: one config, one model, one class for AdmitDiff and both baselines (lerobot style).

``AdmitDiffPolicy(config)`` holds the normalizer, the observation encoder and the noise network, and runs
the sampler named by ``config.sampler``:

    teacher   EDM denoiser, deterministic Heun sampler, ``edm.num_steps`` steps (2N - 1 evaluations)
    student   CTM two-time network, one jump sigma_max -> sigma_min (1 evaluation), optionally chained
    ddpm      Diffusion Policy's DDPM, ``ddpm.num_inference_steps`` ancestral (or ``ddpm.inference: ddim``) steps

Inference API (the same network in training, evaluation and deployment):
    predict_chunk(obs_window) -> (B, Tp, 28)  obs keys shaped (B, To, ...)
    executed_points(chunk) -> (B, Ta, 28)     the points that run (what ChunkExecution executes)
    reset(), select_action(obs) -> (28,) | (B, 28)  the step-wise facade: one observation in, one point out
                                           (queues of To and Ta), for a caller without a chunk env

Actions always come out in the 28-d layout of keys.py. The baselines predict D = 25 (no force): their
chunks carry ZEROS in ``keys.ACTION_FORCE`` and ``predicts_force`` is False (position mode ignores F_d).
"""

from __future__ import annotations

import copy
import dataclasses
from collections import deque
from typing import Any, Mapping

import torch
from torch import Tensor, nn

from admitdiff import keys
from admitdiff.models import ctm as ctm_lib
from admitdiff.models import ddpm as ddpm_lib
from admitdiff.models import edm as edm_lib
from admitdiff.models import rng
from admitdiff.models.config import CTMConfig, PolicyConfig
from admitdiff.models.encoders import ObservationEncoder
from admitdiff.models.normalizer import MinMaxNormalizer
from admitdiff.models.unet1d import ConditionalUnet1D

# The sinusoidal time embedding sees time_scale * label. EDM labels c_noise = ln(sigma)/4 span ~[-1.6, 1.1],
# so they are stretched x1000 (as Consistency Policy does); DDPM labels are the integer steps 0..99.
EDM_TIME_SCALE = 1000.0
DDPM_TIME_SCALE = 1.0


class DiffusionNet(nn.Module):
    """Observation encoder + conditional U-Net. ``two_time`` for the CTM student."""

    def __init__(self, config: PolicyConfig, two_time: bool) -> None:
        super().__init__()
        self.encoder = ObservationEncoder(config)
        heads = {n: sl.stop - sl.start for n, sl in config.head_slices.items()}
        scale = DDPM_TIME_SCALE if config.sampler == "ddpm" else EDM_TIME_SCALE
        self.unet = ConditionalUnet1D(config.action_dim, self.encoder.cond_dim, config.pred_horizon, config.unet,
                                      heads, two_time=two_time, time_scale=scale)


class AdmitDiffPolicy(nn.Module):
    """The policy facade: normalizer + observation encoder + noise network + the sampler of ``config``.

    Args:
        config (PolicyConfig or dict): the one config of the policy (``models.config``): method (admitdiff /
            cp / dp), sampler (teacher / student / ddpm), horizons To / Tp / Ta, observation keys, network
            sizes. An export's ``config.json`` holds it; the data windows and the executed chunk derive from it.

    .. note:: Inference comes in two forms over the same network. ``predict_chunk(window)`` maps an
        observation window (B, To, ...) to a chunk (B, Tp, 28) and ``executed_points`` keeps the Ta points
        that run; ``evaluation.policy_module.ChunkPolicy`` wraps the two as the TensorDict module the
        evaluation's collector drives through ``ChunkExecution``. ``select_action`` is the step-wise
        facade (LeRobot style: one observation in, one point out, queues of To and Ta) for a caller that
        has no chunk-executing env.

    Examples:
        >>> policy = AdmitDiffPolicy(PolicyConfig(method="admitdiff", sampler="student", task="drawer",
        ...                                       cameras=(), object_state_dim=3))
        >>> policy.set_stats(stats)                      # the store's normalizer stats
        >>> window = {k: torch.zeros(1, 2, *shape) for k, shape in policy.config.obs_spec().items()}
        >>> policy.executed_points(policy.predict_chunk(window)).shape
        torch.Size([1, 8, 28])
    """

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        if isinstance(config, Mapping):
            config = PolicyConfig.from_dict(config)
        self.config = config
        self.normalizer = MinMaxNormalizer(config.normalized_dims())
        self.net = DiffusionNet(config, two_time=config.sampler == "student")
        self.ddpm_schedule = (ddpm_lib.DDPMSchedule.squared_cosine(config.ddpm.num_train_steps, config.ddpm.max_beta)
                              if config.sampler == "ddpm" else None)
        self.reset()

    # ---- properties --------------------------------------------------------------------------------
    @property
    def predicts_force(self) -> bool:
        return self.config.predicts_force

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def set_stats(self, stats: Mapping[str, Tensor]) -> None:
        """Fit the normalizer from the store's stats (flat keys "{key}.min" / "{key}.max") and, with cameras, the
        image encoders' channel mean / std ("{camera_key}.mean" / ".std")."""
        self.normalizer.load_stats(stats)
        self.net.encoder.set_stats(stats)

    def num_network_evaluations(self, num_steps: int | None = None) -> int:
        """Noise-network evaluations per predicted chunk."""
        c = self.config
        if c.sampler == "teacher":
            return edm_lib.heun_evaluations(num_steps or c.edm.num_steps)
        if c.sampler == "student":
            return len(c.ctm.sample_sigmas) + 1
        return num_steps or c.ddpm.num_inference_steps

    # ---- input preparation -------------------------------------------------------------------------
    def prepare_obs(self, obs: Mapping[str, Tensor], generator: rng.Generator = None) -> dict[str, Tensor]:
        """Observation window (keys (B, To, ...)) -> cropped images (uint8) + normalized low-dim obs."""
        out: dict[str, Tensor] = {}
        for key, d in self.config.lowdim_dims.items():
            x = _get(obs, key, self.config)
            full = self.config.obs_spec()[key][0]
            if x.dim() != 3 or x.shape[1] != self.config.obs_horizon or x.shape[2] != full:
                raise ValueError(f"observation {key!r}: expected shape (B, To={self.config.obs_horizon}, {full}), "
                                 f"got {tuple(x.shape)}")
            x = self.normalizer.normalize(key, x[..., :d].to(self._dtype))
            if key == keys.WRENCH and self.config.force_obs_clip is not None:
                x = x.clamp(-self.config.force_obs_clip, self.config.force_obs_clip)  # training support
            out[key] = x
        for key in self.config.camera_keys:
            out[key] = _get(obs, key, self.config)
        return self.net.encoder.crop(out, generator)

    def prepare_actions(self, action: Tensor) -> Tensor:
        """Ground-truth chunk (B, Tp, 28) -> normalized (B, Tp, D) (D = 25 for the baselines)."""
        c = self.config
        if action.dim() != 3 or action.shape[1] != c.pred_horizon or action.shape[2] not in (keys.ACTION_DIM,
                                                                                           c.action_dim):
            raise ValueError(f"{keys.ACTION}: expected shape (B, Tp={c.pred_horizon}, {keys.ACTION_DIM}), "
                             f"got {tuple(action.shape)}")
        return self.normalizer.normalize(keys.ACTION, action[..., :c.action_dim].to(self._dtype))

    def _mask(self, batch: Mapping[str, Tensor], x0: Tensor) -> Tensor | None:
        try:
            mask = batch[keys.PAD_MASK]
        except KeyError:
            return None
        if mask.shape != x0.shape[:2]:
            raise ValueError(f"{keys.PAD_MASK}: expected shape {tuple(x0.shape[:2])}, got {tuple(mask.shape)}")
        return mask.bool()

    @property
    def _dtype(self) -> torch.dtype:
        return next(self.parameters()).dtype

    # ---- the network as the functions the samplers need ---------------------------------------------
    def denoise(self, x: Tensor, sigma: Tensor, cond: Tensor) -> Tensor:
        """EDM denoiser D(x; sigma) (teacher)."""
        return edm_lib.edm_denoise(lambda xi, cn, c: self.net.unet(xi, cn, c), x, sigma, cond,
                                   self.config.edm.sigma_data)

    def _two_time(self, xi: Tensor, cn_t: Tensor, c: Tensor, cn_s: Tensor) -> Tensor:
        return self.net.unet(xi, cn_t, c, cn_s)

    def g(self, x: Tensor, t: Tensor, s: Tensor, cond: Tensor) -> Tensor:
        """CTM g(x, t, s) (student)."""
        return ctm_lib.ctm_g(self._two_time, x, t, s, cond, self.config.edm.sigma_data)

    def jump(self, x: Tensor, t: Tensor, s: Tensor, cond: Tensor) -> Tensor:
        """CTM G(x, t, s) (student): jump along the PF-ODE from t to s <= t."""
        return ctm_lib.ctm_G(x, self.g(x, t, s, cond), t, s)

    def eps(self, x: Tensor, k: Tensor, cond: Tensor) -> Tensor:
        """DDPM noise prediction."""
        return self.net.unet(x, k.to(x.dtype), cond)

    # ---- losses --------------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, Tensor], generator: rng.Generator = None) -> dict[str, Tensor]:
        """Teacher (EDM, paper Eq. L_DSM) or DDPM loss on a batch of windows.
        Returns {"loss": weighted total, "<head>": per-head batch mean}. ``generator`` (``models.rng``): the crops',
        noise levels' and noise's draws; a ``GlobalBatchRNG`` draws them for the global batch (DDP)."""
        c = self.config
        if c.sampler == "student":
            raise RuntimeError("a CTM student trains with distillation_loss(batch, teacher, target)")
        nobs = self.prepare_obs(batch, generator)
        x0 = self.prepare_actions(_get(batch, keys.ACTION, c))
        mask = self._mask(batch, x0)
        cond = self.net.encoder(nobs)
        if c.sampler == "teacher":
            per = edm_lib.edm_training_loss(self.denoise, x0, cond, c.head_slices, c.edm.sigma_data, c.edm.p_mean,
                                            c.edm.p_std, c.edm.huber_c, c.edm.loss_weighting, mask, generator,
                                            metric=c.edm.score_metric)
        else:
            per = ddpm_lib.ddpm_losses(self.eps, x0, cond, self.ddpm_schedule, c.head_slices, mask, generator)
        return _summarize(per, c.head_loss_weights)

    def distillation_loss(self, batch: Mapping[str, Tensor], teacher: "AdmitDiffPolicy", target: "AdmitDiffPolicy",
                          generator: rng.Generator = None) -> dict[str, Tensor]:
        """Student loss L_cons = k0 L_CTM + k1 L_DSM (see ``models.ctm``). ``teacher`` is frozen; ``target``
        is the EMA target network (frozen parameters). The images are cropped once, by the student, and the
        same pixels condition all three networks (each through its own encoder)."""
        c = self.config
        if c.sampler != "student":
            raise RuntimeError(f"distillation_loss needs a student policy, this one is {c.sampler!r}")
        if teacher.config.sampler != "teacher" or target.config.sampler != "student":
            raise ValueError("distillation_loss(batch, teacher, target): got samplers "
                             f"{teacher.config.sampler!r}, {target.config.sampler!r}")
        nobs = self.prepare_obs(batch, generator)
        x0 = self.prepare_actions(_get(batch, keys.ACTION, c))
        mask = self._mask(batch, x0)
        cond = self.net.encoder(nobs)
        with torch.no_grad():
            cond_teacher = teacher.net.encoder(nobs)
            cond_target = target.net.encoder(nobs)
        e = c.edm
        grid = ctm_lib.ctm_grid(c.ctm.num_bins, e.sigma_min, e.sigma_max, e.rho, device=x0.device)
        ctm = ctm_lib.ctm_losses(
            student=lambda x, t, s: self.jump(x, t, s, cond),
            target=lambda x, t, s: target.jump(x, t, s, cond_target),
            teacher=lambda x, sig: teacher.denoise(x, sig, cond_teacher),
            x0=x0, grid=grid, ode_steps_max=c.ctm.ode_steps_max, head_slices=c.head_slices, huber_c=e.huber_c,
            mask=mask, generator=generator)
        dsm = edm_lib.edm_training_loss(lambda x, sig, cd: self.g(x, sig, sig, cd), x0, cond, c.head_slices,
                                        e.sigma_data, e.p_mean, e.p_std, e.huber_c, c.ctm.dsm_weighting, mask, generator,
                                        metric=e.score_metric)
        out_ctm = _summarize(ctm, c.head_loss_weights)
        out_dsm = _summarize(dsm, c.head_loss_weights)
        out = {"loss": c.ctm.k_ctm * out_ctm["loss"] + c.ctm.k_dsm * out_dsm["loss"],
               "ctm": out_ctm["loss"], "dsm": out_dsm["loss"]}
        for name in c.head_names:
            out[f"ctm_{name}"] = out_ctm[name]
            out[f"dsm_{name}"] = out_dsm[name]
        return out

    # ---- inference -----------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, cond: Tensor, generator: rng.Generator = None, num_steps: int | None = None,
               init: Tensor | None = None, init_sigma: float | None = None) -> Tensor:
        """Draw normalized chunks (B, Tp, D) given the global conditioning (B, G). ``generator``: one for the
        batch, or one per row (``models.rng``: each row's chunk then independent of the batch it is in).

        ``init`` (B, Tp, D) normalized, with ``init_sigma``: a warm start (issue 23; SDEdit, Meng et al. 2022):
        the sampler starts from ``init + init_sigma * n`` at noise level ``init_sigma`` instead of pure noise
        at sigma_max, so its sample stays near ``init`` in what the noise at that level does not reach. The
        teacher runs its Karras schedule from ``init_sigma`` down (the same number of steps), the CTM student
        jumps from it (and through the chained ``ctm.sample_sigmas`` below it). Not for the DDPM sampler."""
        c = self.config
        b = cond.shape[0]
        shape = (b, c.pred_horizon, c.action_dim)
        noise = rng.randn(shape, generator, device=cond.device, dtype=cond.dtype)
        e = c.edm
        start = e.sigma_max
        if init is not None:
            check_warm_start(c, init_sigma)
            if tuple(init.shape) != shape:
                raise ValueError(f"warm-start init must have shape {shape}, got {tuple(init.shape)}")
            start = float(init_sigma)
        x_T = noise * start + (init.to(noise) if init is not None else 0.0)
        if c.sampler == "teacher":
            sigmas = edm_lib.karras_sigmas(num_steps or e.num_steps, e.sigma_min, start, e.rho, device=cond.device)
            x = edm_lib.sample_heun(self.denoise, x_T, sigmas, cond)
        elif c.sampler == "student":
            if num_steps is not None:
                raise ValueError("the student's steps are set by ctm.sample_sigmas, not num_steps")
            chain = [sg for sg in c.ctm.sample_sigmas if sg < start]
            sigmas = torch.tensor([start, *chain, e.sigma_min], device=cond.device)
            x = ctm_lib.sample_ctm(lambda y, t, s: self.jump(y, t, s, cond), x_T, sigmas, c.ctm.gamma, generator)
        else:
            x = ddpm_lib.sample_ddpm(self.eps, noise, cond, self.ddpm_schedule,
                                     num_steps or c.ddpm.num_inference_steps, c.clip_sample, generator,
                                     c.ddpm.inference, c.ddpm.eta)
        return x.clamp(-1.0, 1.0) if c.clip_sample else x

    @torch.no_grad()
    def predict_chunk(self, obs_window: Mapping[str, Tensor], generator: rng.Generator = None,
                      num_steps: int | None = None, init_chunk: Tensor | None = None,
                      init_sigma: float | None = None, samples: int = 1) -> Tensor:
        """Observation window (keys (B, To, ...)) -> action chunk (B, Tp, 28), SI units, keys.py layout.
        ``init_chunk`` (B, Tp, 28) SI, with ``init_sigma``: :meth:`sample`'s warm start. ``samples`` K > 1:
        (B K, Tp, 28), K chunks of each row (rows b K .. b K + K - 1; a per-row ``generator`` list then has B K
        entries), the observations encoded once (the same as encoding each row K times: eval mode crops at
        the center, the encoder is deterministic)."""
        if samples > 1 and init_chunk is not None:
            raise ValueError("predict_chunk: samples > 1 does not combine with a warm start (init_chunk)")
        crop_gen = generator[::samples] if isinstance(generator, list) else generator   # one per row
        cond = self.net.encoder(self.prepare_obs(obs_window, crop_gen)).repeat_interleave(samples, dim=0)  # (B K, G)
        init = None
        if init_chunk is not None:
            init = self.normalizer.normalize(keys.ACTION, init_chunk[..., :self.config.action_dim].to(cond))
        x = self.normalizer.unnormalize(keys.ACTION, self.sample(cond, generator, num_steps, init, init_sigma))
        if x.shape[-1] < keys.ACTION_DIM:                                              # (B, Tp, D) -> 28
            x = torch.cat([x, x.new_zeros(*x.shape[:-1], keys.ACTION_DIM - x.shape[-1])], dim=-1)
        return x

    def executed_points(self, chunk: Tensor) -> Tensor:
        """(B, Tp, 28) predicted chunk -> (B, Ta, 28) the points that are executed: indices To - 1 ..
        To - 2 + Ta (index To - 1 is the current step, as in Diffusion Policy)."""
        start = self.config.obs_horizon - 1
        out = chunk[:, start:start + self.config.action_horizon]
        if out.shape[1] != self.config.action_horizon:
            raise ValueError(f"chunk of {chunk.shape[1]} points is too short for To={self.config.obs_horizon}, "
                             f"Ta={self.config.action_horizon}")
        return out

    def reset(self) -> None:
        self._obs_queue: deque[dict[str, Tensor]] = deque(maxlen=self.config.obs_horizon)
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.action_horizon)

    @torch.no_grad()
    def select_action(self, obs: Mapping[str, Tensor], generator: torch.Generator | None = None) -> Tensor:
        """One step of observation (keys shaped (...) or (B, ...)) -> the next action (28,) or (B, 28).

        Keeps the last To observations (padded with the first one after ``reset``) and executes
        Ta = action_horizon actions of each chunk, starting at chunk index To - 1 (the current step)."""
        c = self.config
        spec = c.obs_spec()
        step: dict[str, Tensor] = {}
        batched = None
        for key, shape in spec.items():
            x = torch.as_tensor(_get(obs, key, c))
            if tuple(x.shape[-len(shape):]) != shape or x.dim() not in (len(shape), len(shape) + 1):
                raise ValueError(f"observation {key!r}: expected shape {shape} or (B, {', '.join(map(str, shape))}), "
                                 f"got {tuple(x.shape)}")
            is_batched = x.dim() == len(shape) + 1
            if batched is not None and is_batched != batched:
                raise ValueError(f"observation {key!r}: batched and unbatched keys mixed (shape {tuple(x.shape)})")
            batched = is_batched
            step[key] = (x if is_batched else x[None]).to(self.device)
        sizes = {k: v.shape[0] for k, v in step.items()}
        if len(set(sizes.values())) != 1:
            raise ValueError(f"observation batch sizes differ: {sizes}")
        if not self._obs_queue:
            for _ in range(c.obs_horizon):
                self._obs_queue.append(step)
        else:
            self._obs_queue.append(step)
        if not self._action_queue:
            window = {k: torch.stack([o[k] for o in self._obs_queue], dim=1) for k in spec}  # (B, To, ...)
            chunk = self.executed_points(self.predict_chunk(window, generator))                # (B, Ta, 28)
            self._action_queue.extend(chunk.unbind(1))
        action = self._action_queue.popleft()                                                  # (B, 28)
        return action if batched else action[0]

    # ---- teacher -> student --------------------------------------------------------------------------
    @classmethod
    def student_from_teacher(cls, teacher: "AdmitDiffPolicy", ctm: CTMConfig | None = None) -> "AdmitDiffPolicy":
        """A CTM student with the teacher's architecture and weights (incl. normalizer); its new stop-time
        embedding is zero-initialized, so at initialization g(x, t, s) == D_teacher(x; t) for every s."""
        if teacher.config.sampler != "teacher":
            raise ValueError(f"student_from_teacher needs an EDM teacher, got sampler {teacher.config.sampler!r}")
        cfg = dataclasses.replace(copy.deepcopy(teacher.config), sampler="student",
                                  ctm=copy.deepcopy(ctm) if ctm is not None else copy.deepcopy(teacher.config.ctm))
        student = cls(cfg).to(teacher.device)
        missing, unexpected = student.load_state_dict(teacher.state_dict(), strict=False)
        bad = [k for k in missing if ".s_embed." not in k]
        if bad or unexpected:
            raise RuntimeError(f"teacher -> student weight transfer mismatch: missing {bad}, unexpected {unexpected}")
        return student


def check_warm_start(config: PolicyConfig, sigma: float | None) -> None:
    """A warm start's noise level (:meth:`AdmitDiffPolicy.sample`'s ``init_sigma``, ``ChunkPolicy``'s
    ``warm_start``) must lie in (sigma_min, sigma_max] of an EDM sampler (teacher or student); ValueError else."""
    e = config.edm
    if config.sampler == "ddpm" or sigma is None or not e.sigma_min < sigma <= e.sigma_max:
        raise ValueError(f"a warm start: warm_start must be in ({e.sigma_min}, {e.sigma_max}] with the teacher or "
                         f"student sampler, got {sigma!r} ({config.sampler})")


def _get(obs: Mapping[str, Any], key: str, config: PolicyConfig) -> Tensor:
    try:
        return obs[key]
    except KeyError:
        available = sorted(obs.keys()) if hasattr(obs, "keys") else "?"
        expected = sorted(config.obs_spec()) if key != keys.ACTION else [keys.ACTION]
        raise KeyError(f"missing key {key!r}: the policy expects {expected}; got {available}") from None


def _summarize(per_head: Mapping[str, Tensor], weights: Mapping[str, float]) -> dict[str, Tensor]:
    out = {"loss": edm_lib.weighted_total(per_head, weights)}
    out.update({n: v.mean() for n, v in per_head.items()})
    return out
