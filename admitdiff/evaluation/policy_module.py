"""The policy as a TensorDict module: an observation window in, a whole chunk of Ta action points out.

It reads the observation stacks ``ChunkExecution`` writes ((..., Ta, ...) per key: every step of the last
chunk, or Ta copies of the reset observation), takes the last To steps as the window, predicts one chunk
for every env of the batch in ONE forward pass and writes the Ta points the policy's config executes.

Options (issue 23, off by default: the paper executes each chunk as predicted): ``blend_points = n`` cross-fades
the first n points of each new chunk from the previous chunk's prediction for the same times (its predicted
points after the executed ones), so two chunks that disagree by d hand over in n + 1 steps of d / (n + 1)
instead of one step of d. ``ensemble = m`` is ACT's temporal ensembling (Zhao et al. 2023, Sec. IV): every
executed point is the weighted mean of the predictions of every kept chunk that covers its time, the k-th
oldest weighted exp(-m k); with a short execution horizon (``admitdiff eval --execute-points``) each point
averages many independent samples, so the spread of the sampler shrinks by up to the square root of their
number. ACT's weights change the set of averaged chunks with a step at every hand-over (the newest enters, the
oldest leaves, each at full weight); ``ensemble_taper`` multiplies each prediction's weight by a Hann window
over its own points, so every chunk fades in and out (overlap-add) and the hand-over is as smooth as the rest.
``warm_start = sigma`` starts each chunk's sampler from the previous chunk's prediction for the same
times (shifted by the Ta executed points, its last point held), noised to ``sigma`` (SDEdit): consecutive
chunks then agree in what that noise level does not reach, instead of being independent draws.
``samples_per_chunk = K`` draws K chunks for every observation in the same batched forward pass and executes
their mean: the sampler's spread for one observation (the drawer's 7-11 mm per point, docs/results.md) shrinks
by sqrt(K), at K times the network evaluations; the mean of a multimodal distribution can lie between its
modes, as temporal ensembling's can. ``finger_cutoff_hz = f`` low-passes the executed finger targets (first
order, ``geometry_np.lowpass_alpha`` at the 10 Hz policy rate) across points and chunks: a wobble of the predicted grasp from chunk to chunk (which the
position-controlled fingers press into the handle, and the wrist sensor reads as force) is damped, while a slow
closing of the hand passes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from admitdiff import keys
from admitdiff.envs.base import EPISODE_SEED
from admitdiff.geometry_np import lowpass_alpha
from admitdiff.models import rng
from admitdiff.models.policy import check_warm_start

LATENCY = "policy_latency_s"   # (1,) s, wall time of the forward pass that predicted this chunk (whole batch)


@dataclass(frozen=True)
class ChunkOptions:
    """How an evaluation executes a policy's chunks: issue 23's options, each off by default (the paper's
    execution). One value, from the CLI (``admitdiff eval``) or a study's preset to :func:`evaluate` and every
    worker's :class:`ChunkPolicy`.

    Args:
        execute_points: points of every chunk executed before the next prediction (To <= n <= the export's Ta,
            ``rollout.set_execute_points``); None: the export's Ta.
        blend_points, ensemble, ensemble_taper, warm_start, samples_per_chunk, finger_cutoff_hz, pos_offset_m:
            the :class:`ChunkPolicy` keyword arguments of those names (their meaning and defaults there).
    """

    execute_points: int | None = None
    blend_points: int = 0
    ensemble: float | None = None
    ensemble_taper: bool = False
    warm_start: float | None = None
    samples_per_chunk: int = 1
    finger_cutoff_hz: float | None = None
    pos_offset_m: tuple[float, float, float] | None = None

    def module_kwargs(self) -> dict:
        """:class:`ChunkPolicy`'s keyword arguments, as meta.json's ``execution`` records them: ``blend_points``
        and ``ensemble`` always, each other option only where it is set (earlier cells' meta.json did not have
        them, and the report reads an absent one as off)."""
        kw: dict = {"blend_points": int(self.blend_points), "ensemble": self.ensemble}
        if self.warm_start is not None:
            kw["warm_start"] = float(self.warm_start)
        if self.ensemble_taper:
            kw["ensemble_taper"] = True
        if self.samples_per_chunk != 1:
            kw["samples_per_chunk"] = self.samples_per_chunk
        if self.finger_cutoff_hz is not None:
            kw["finger_cutoff_hz"] = float(self.finger_cutoff_hz)
        if self.pos_offset_m is not None:
            kw["pos_offset_m"] = [float(v) for v in self.pos_offset_m]
        return kw


class ChunkPolicy(TensorDictModuleBase):
    """A chunk policy over an ``AdmitDiffPolicy`` for envs stepped through ``ChunkExecution``.

    Keyword Args:
        policy (AdmitDiffPolicy): the loaded export; its config sets To (``obs_horizon``), Ta
            (``action_horizon``) and the observation keys.
        seed (int): seeds the sampler's noise. Every episode draws from its own generator, seeded by
            ``models.rng.mix_seed(seed, world seed)`` (the env's ``episode_seed``) when the episode starts, so an
            episode samples the same chunks whichever worker, batch or backend runs it. Without an
            ``episode_seed`` in the input, one generator seeded by ``seed`` draws for the whole batch.
        num_steps (int, optional): sampler steps for the teacher / DDPM (default: the config's).
        blend_points (int): n >= 0 points of each new chunk cross-faded from the previous chunk's overlap
            (point k gets weight (k + 1) / (n + 1), the previous prediction the rest; linear in every action
            component, rotation6d included: the executor orthonormalizes it). 0 (default) executes every
            chunk as predicted. At most Tp - To + 1 - Ta (the overlap). A fresh episode (``chunk_valid`` all
            False, the reset's output) starts without blending.
        ensemble (float, optional): m >= 0 turns on temporal ensembling (ACT): the chunk's points To - 1 ..
            Tp - 1 are kept for the steps they predict, and each executed point is sum_k w_k a_k / sum_k w_k over
            the kept predictions of its step, oldest first, w_k = exp(-m k) (ACT's m = 0.01: nearly the plain
            mean). A fresh episode starts from its own first chunk. None (default): off. Not with
            ``blend_points``.
        ensemble_taper (bool): with ``ensemble``, weight the kept prediction's point i (of its H = Tp - To + 1
            points from the step it was made) by sin^2(pi (i + 1) / (H + 1)) too: new chunks enter and old ones
            leave with small weights. False (default): ACT's weights alone.
        warm_start (float, optional): sigma (normalized action units, sigma_min < sigma <= sigma_max) at which
            each chunk's sampler starts from the row's previous chunk, shifted by Ta (``AdmitDiffPolicy.sample``'s
            ``init``); a fresh episode's first chunk is a full sample. None (default): every chunk from pure
            noise (the paper). Teacher and student samplers; with either of the options above or alone.
        samples_per_chunk (int): K >= 1 chunks sampled per observation (the batch rows repeated K times, each
            episode's K draws in turn from its own generator), their mean the chunk; 1 (default): one sample
            (the paper). Not with ``warm_start``.
        finger_cutoff_hz (float, optional): f > 0 (Hz): every executed point's 16 finger targets (rad) pass a
            first-order low-pass y += a (x - y), a = ``lowpass_alpha(f, 0.1 s)``, applied after the options
            above, point by point and across chunks; a fresh episode starts from its first point. None
            (default): the fingers as predicted (the paper).
        pos_offset_m (sequence of 3 floats, optional): a constant world-frame offset (m) added to every
            executed point's p_d after all of the above (a probe of where the policy holds an object, or a
            calibration offset between a policy's frame and a robot's). None (default): p_d as predicted.

    Writes ``action`` (..., Ta, 28) float64, the executed points of the predicted chunk
    (``AdmitDiffPolicy.executed_points``: indices To - 1 .. To - 2 + Ta), and ``policy_latency_s`` (..., 1).

    .. note:: Stateless with ``blend_points=0``: the observation window comes from the env's own stacked
        output, so no per-env queue has to be reset. It needs Ta >= To (the window lies inside the last
        chunk). With blending it keeps each batch row's previous chunk, reset by the env's own reset signal.

    Examples:
        >>> module = ChunkPolicy(policy=load_policy("runs/drawer/admitdiff/export"))
        >>> td = env.reset()              # env = make_env("drawer", mode="admittance", action_horizon=8)
        >>> module(td)["action"].shape
        torch.Size([8, 28])
    """

    def __init__(self, *, policy, seed: int = 0, num_steps: int | None = None, blend_points: int = 0,
                 ensemble: float | None = None, warm_start: float | None = None,
                 samples_per_chunk: int = 1, finger_cutoff_hz: float | None = None, ensemble_taper: bool = False,
                 pos_offset_m=None):
        super().__init__()
        c = policy.config
        self.pos_offset = None     # (28,) the action's offset: pos_offset_m on p_d, 0 elsewhere
        if pos_offset_m is not None:
            d = torch.as_tensor(pos_offset_m, dtype=torch.float64)
            if d.shape != (3,) or not torch.isfinite(d).all():
                raise ValueError(f"pos_offset_m must be 3 finite numbers (m, world frame), got {pos_offset_m!r}")
            self.pos_offset = torch.zeros(keys.ACTION_DIM, dtype=torch.float64)
            self.pos_offset[keys.ACTION_POS] = d
        if isinstance(samples_per_chunk, bool) or int(samples_per_chunk) != samples_per_chunk or \
                samples_per_chunk < 1 or (samples_per_chunk > 1 and warm_start is not None):
            raise ValueError(f"samples_per_chunk must be an int >= 1 and not combined with warm_start, got "
                             f"{samples_per_chunk!r} (warm_start={warm_start!r})")
        self.samples_per_chunk = int(samples_per_chunk)
        self.finger_alpha = None if finger_cutoff_hz is None else lowpass_alpha(finger_cutoff_hz, keys.POLICY_DT)
        self._fingers: torch.Tensor | None = None   # (B, 16) each row's last executed finger targets, rad
        if warm_start is not None:
            check_warm_start(c, warm_start)
        self.warm_start = None if warm_start is None else float(warm_start)
        self._prev: torch.Tensor | None = None    # (B, Tp, 28) each row's last predicted chunk (warm start)
        if ensemble is not None and (not float(ensemble) >= 0 or blend_points):
            raise ValueError(f"ensemble must be a number >= 0 (or None) and not combined with blend_points, got "
                             f"ensemble={ensemble!r}, blend_points={blend_points!r}")
        self.ensemble = None if ensemble is None else float(ensemble)
        if ensemble_taper and ensemble is None:
            raise ValueError("ensemble_taper needs ensemble (the decay m of temporal ensembling)")
        self.ensemble_taper = bool(ensemble_taper)
        self._hist: torch.Tensor | None = None    # (B, K, H, 28) kept predictions (ensemble), oldest first
        self._age: list[int] = []                 # (K,) steps since each was predicted
        self._kept: torch.Tensor | None = None    # (B, K) bool: the prediction belongs to the row's episode
        if c.action_horizon < c.obs_horizon:
            raise ValueError(f"chunk execution needs action_horizon >= obs_horizon, got {c.action_horizon} < "
                             f"{c.obs_horizon}")
        overlap = c.pred_horizon - c.obs_horizon + 1 - c.action_horizon
        if isinstance(blend_points, bool) or int(blend_points) != blend_points or not 0 <= blend_points <= overlap:
            raise ValueError(f"blend_points must be an int in [0, {overlap}] (the chunks' overlap Tp - To + 1 - Ta), "
                             f"got {blend_points!r}")
        self.blend_points = int(blend_points)
        self._tail: torch.Tensor | None = None   # (B, overlap, 28): the previous chunk's points after Ta
        self.policy = policy.eval()
        self.obs_horizon, self.action_horizon = int(c.obs_horizon), int(c.action_horizon)
        self.obs_keys = list(c.obs_spec())
        self.in_keys = list(self.obs_keys)
        self.out_keys = ["action", LATENCY]
        self.num_steps = num_steps
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self._streams: list[tuple[int, torch.Generator] | None] = []   # per batch row: (world seed, generator)

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        batched = td.batch_dims > 0
        window = {}
        for key in self.obs_keys:
            x = td.get(key)                                      # (B, Ta, ...) or (Ta, ...)
            x = x if batched else x.unsqueeze(0)
            window[key] = x[:, -self.obs_horizon:].to(self.policy.device)   # (B, To, ...)
        seeded = EPISODE_SEED in td.keys()
        stateful = seeded or self.warm_start is not None or self.blend_points or self.ensemble is not None or \
            self.finger_alpha is not None
        fresh = self._fresh(td, batched) if stateful else None          # (B,) bool, read once per call
        t0 = time.perf_counter()
        gen = self._episode_generators(td, batched, fresh) if seeded else self.generator
        if self.warm_start is None:
            chunk = self._mean_chunk(window, gen)                                      # (B, Tp, 28)
        else:
            chunk = self._warm_chunk(window, gen, fresh)
        latency = time.perf_counter() - t0
        action = self.policy.executed_points(chunk).to(torch.float64).cpu()          # (B, Ta, 28)
        if self.blend_points:
            action = self._blend(action, chunk.to(torch.float64).cpu(), fresh)
        elif self.ensemble is not None:
            action = self._ensemble(chunk.to(torch.float64).cpu(), fresh)
        if self.finger_alpha is not None:
            action = self._lowpass_fingers(action, fresh)
        if self.pos_offset is not None:   # out of place: ``action`` may view the kept chunk
            action = action + self.pos_offset                                          # (B, Ta, 28), p_d m, world
        lat = torch.full((action.shape[0], 1), latency, dtype=torch.float64)
        td.set("action", action if batched else action[0])
        td.set(LATENCY, lat if batched else lat[0])
        return td

    def _mean_chunk(self, window: dict, gen) -> torch.Tensor:
        """(B, Tp, 28): the mean of ``samples_per_chunk`` chunks sampled for each row's window in one pass."""
        k = self.samples_per_chunk
        if k == 1:
            return self.policy.predict_chunk(window, gen, self.num_steps)
        rows = next(iter(window.values())).shape[0]
        gens = [g for g in gen for _ in range(k)] if isinstance(gen, list) else gen
        chunks = self.policy.predict_chunk(window, gens, self.num_steps, samples=k)  # (B K, Tp, 28)
        return chunks.reshape(rows, k, *chunks.shape[1:]).mean(dim=1)

    def _warm_chunk(self, window: dict, gen, fresh: torch.Tensor) -> torch.Tensor:
        """Predict (B, Tp, 28): rows with a previous chunk warm-started from it shifted by Ta (the last point
        held), fresh rows from pure noise; one forward pass when all rows are alike, two otherwise."""
        n_rows = next(iter(window.values())).shape[0]
        prev = self._prev if self._prev is not None and self._prev.shape[0] == n_rows else None
        warm = torch.zeros(n_rows, dtype=torch.bool) if prev is None else ~fresh
        chunk = None
        for rows, is_warm in ((torch.nonzero(~warm).flatten(), False), (torch.nonzero(warm).flatten(), True)):
            if not len(rows):
                continue
            sub_gen = [gen[i] for i in rows.tolist()] if isinstance(gen, list) else gen
            sub_win = {k: v[rows.to(v.device)] for k, v in window.items()}
            init = None
            if is_warm:
                ta, p = self.action_horizon, prev[rows.to(prev.device)]                                 # (b, Tp, 28)
                init = torch.cat([p[:, ta:], p[:, -1:].expand(-1, ta, -1)], dim=1)       # Ta steps later
            out = self.policy.predict_chunk(sub_win, sub_gen, self.num_steps, init_chunk=init,
                                            init_sigma=self.warm_start if is_warm else None)
            if len(rows) == n_rows:
                chunk = out
                break
            chunk = out.new_zeros(n_rows, *out.shape[1:]) if chunk is None else chunk
            chunk[rows.to(out.device)] = out
        self._prev = chunk.detach().clone()
        return chunk

    def _episode_generators(self, td: TensorDictBase, batched: bool, fresh: torch.Tensor) -> list[torch.Generator]:
        """One generator per batch row, (re)seeded from the row's world seed when its episode starts."""
        seeds = td.get(EPISODE_SEED)                             # (B, Ta, 1) or (Ta, 1): the same in a chunk
        seeds = seeds.reshape(seeds.shape[0] if batched else 1, -1)[:, -1]                   # (B,)
        fresh = fresh.tolist()
        if len(self._streams) != len(seeds):
            self._streams = [None] * len(seeds)
        for b, (s, new) in enumerate(zip(seeds.tolist(), fresh)):
            row = self._streams[b]
            if new or row is None or row[0] != s:
                self._streams[b] = (s, torch.Generator().manual_seed(rng.mix_seed(self.seed, s)))
        return [g for _, g in self._streams]

    def _fresh(self, td: TensorDictBase, batched: bool) -> torch.Tensor:
        """(B,) bool: rows whose env was just reset (its output's chunk_valid all False) or have no history."""
        from admitdiff.envs.transforms import CHUNK_VALID

        valid = td.get(CHUNK_VALID, None)
        if valid is None:
            raise KeyError(f"ChunkPolicy needs the env's {CHUNK_VALID!r} to see episode starts")
        valid = valid if batched else valid[None]
        return ~valid.reshape(valid.shape[0], -1).any(dim=1)

    def _blend(self, action: torch.Tensor, chunk: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
        """Cross-fade the first n points of ``action`` (B, Ta, 28) from the kept tail; keep this chunk's tail."""
        n, start = self.blend_points, self.obs_horizon - 1 + self.action_horizon
        out = action.clone()
        if self._tail is not None and self._tail.shape[0] == action.shape[0]:
            w_new = torch.arange(1, n + 1, dtype=torch.float64)[:, None] / (n + 1)         # (n, 1)
            mixed = w_new * action[:, :n] + (1 - w_new) * self._tail[:, :n]
            keep = (~fresh)[:, None, None]
            out[:, :n] = torch.where(keep, mixed, action[:, :n])
        self._tail = chunk[:, start:].clone()
        return out

    def _ensemble(self, chunk: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
        """The Ta executed points as ACT's weighted mean over every kept prediction of their steps."""
        pts = chunk[:, self.obs_horizon - 1:]                    # (B, H, 28): steps 0 .. H-1 from now
        n_rows, horizon = pts.shape[0], pts.shape[1]
        if self._hist is None or self._hist.shape[0] != n_rows:
            self._hist, self._age = pts.new_zeros(n_rows, 0, horizon, pts.shape[-1]), []
            self._kept = torch.zeros(n_rows, 0, dtype=torch.bool)
        # last call's predictions are Ta steps older now; drop those with no point left at or after this step
        age = [a + self.action_horizon for a in self._age]
        keep = [i for i, a in enumerate(age) if a < horizon]
        self._hist = torch.cat([self._hist[:, keep], pts[:, None]], dim=1)          # (B, K, H, 28)
        self._age = [age[i] for i in keep] + [0]
        self._kept = torch.cat([self._kept[:, keep] & ~fresh[:, None], torch.ones_like(fresh)[:, None]], dim=1)
        out = torch.empty(n_rows, self.action_horizon, pts.shape[-1], dtype=torch.float64)
        for j in range(self.action_horizon):
            cover = [k for k, a in enumerate(self._age) if a + j < horizon]            # oldest first
            vals = torch.stack([self._hist[:, k, self._age[k] + j] for k in cover], dim=1)   # (B, k, 28)
            w = torch.exp(-self.ensemble * torch.arange(len(cover), dtype=torch.float64))    # (k,)
            if self.ensemble_taper:   # Hann window over each prediction's own index i = age + j of this step
                i = torch.tensor([self._age[k] + j for k in cover], dtype=torch.float64)
                w = w * torch.sin(torch.pi * (i + 1) / (horizon + 1)) ** 2
            w = w[None] * self._kept[:, cover].to(torch.float64)                            # (B, k)
            out[:, j] = (w[..., None] * vals).sum(1) / w.sum(1, keepdim=True)
        return out

    def _lowpass_fingers(self, action: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
        """``action`` (B, Ta, 28) with its finger targets low-passed point by point from each row's last one
        (a fresh row, or a batch of another size, starts from its first point: y_0 = x_0)."""
        out, a = action.clone(), self.finger_alpha
        x = action[:, :, keys.ACTION_FINGERS]                                          # (B, Ta, 16) rad
        prev = self._fingers if self._fingers is not None and self._fingers.shape[0] == x.shape[0] else x[:, 0]
        y = torch.where(fresh[:, None], x[:, 0], prev)                                 # (B, 16)
        for j in range(x.shape[1]):
            y = y + a * (x[:, j] - y)
            out[:, j, keys.ACTION_FINGERS] = y
        self._fingers = y.clone()
        return out
