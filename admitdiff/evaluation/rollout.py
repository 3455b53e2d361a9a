"""``admitdiff eval``: run an exported policy through the task env with a TorchRL collector, write results.

- The env is the one execution path, ``envs.make_env(task, mode=..., action_horizon=Ta)``:
  ``TransformedEnv(AdmitDiffEnv, ChunkExecution)``, one step per chunk of Ta points (10 Hz points,
  500 Hz admittance or position execution inside); ``workers > 1`` runs a ``ParallelEnv`` of them.
  Ta comes from the policy export; the mode from the method (``admittance``, or ``position`` for the
  baselines and the "w/o FC" ablation).
- The policy is ``evaluation.policy_module.ChunkPolicy``: the last To observations of the env's stacked
  output in, a whole chunk out, for every env of the batch in one forward pass.
- The episodes' world seeds are ``evaluation_seeds(seed, trials, split)`` (>= ``EPISODE_SEED_MIN``, disjoint from
  the demonstration seeds; the ``dev`` and ``test`` splits disjoint from each other), dealt round-robin to the
  envs, which run their share first; every episode also draws its own sampler noise from (seed, world seed).
  So an episode's result depends on its seed, not on how many workers ran or where (``--backend ray``:
  ``evaluation.ray_backend``). Short episodes (quick successes, early failures) cannot crowd out long ones:
  the results are the named seeds' episodes.
- Per episode: success, duration, contact-force mean/std/peak, force-tracking RMSE (admittance mode),
  jerk, policy latency (``evaluation.metrics``). Written to ``results/<run>/`` (``evaluation.results``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import subprocess
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from admitdiff import keys
from admitdiff.errors import UserError
from admitdiff.envs.base import EPISODE_SEED, EPISODE_SEED_MIN, TRACE_KEYS
from admitdiff.envs.transforms import CHUNK_VALID, TRACE_VALID
from admitdiff.evaluation.metrics import episode_metrics
from admitdiff.evaluation.policy_module import LATENCY, ChunkOptions, ChunkPolicy
from admitdiff.evaluation.results import atomic_write_json, summarize, write_episodes_csv, write_traces


def method_label(export_config: dict, mode: str) -> str:
    m = export_config["method"]
    if m == "admitdiff" and mode == "position":
        return "admitdiff_wo_fc"
    return m


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                              cwd=Path(__file__).resolve().parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _make_env(task: str, mode: str, action_horizon: int, cameras: tuple[str, ...], image_size: int,
              max_seconds: float | None = None, admittance_overrides: dict | None = None,
              episode_seeds: tuple[int, ...] = ()):
    """The evaluation's env; its first resets use ``episode_seeds`` (its share of the evaluation's seeds).
    ``admittance_overrides``: fields of the task's admittance config to replace (e.g. the protective limit)."""
    from admitdiff.envs import make_env

    env = make_env(task, mode=mode, action_horizon=action_horizon, low_dim=not cameras,
                   cameras=cameras or None, image_size=image_size, max_seconds=max_seconds,
                   admittance_overrides=admittance_overrides)
    env.base_env.schedule_episodes(episode_seeds)
    return env


class EpisodeAssembler:
    """Whole episodes out of collected batches, keyed by world seed: the steps of the ``wanted`` seeds' episodes,
    each in order, whatever worker, batch layout or interleaving produced them (a ``ParallelEnv``'s (n_envs, T)
    batches, a Ray worker's (T,) ones). A step belongs to the episode of its root ``episode_seed`` (the
    observation it acted on); an episode is complete at its ``("next", "done")``. Episodes of other seeds (an
    env's extra episodes after its share) and incomplete ones (a lost worker's) are dropped; a seed completed
    twice keeps its first episode (a rerun of the same seed is the same episode), so merging is idempotent."""

    def __init__(self, wanted: list[int]) -> None:
        self.wanted = [int(s) for s in wanted]
        self._wanted = set(self.wanted)
        self.complete: dict[int, list[TensorDictBase]] = {}
        self._current: dict[int, list[TensorDictBase]] = {}
        self.steps = 0

    def add(self, batch: TensorDictBase) -> None:
        b2 = batch if batch.batch_dims == 2 else batch.unsqueeze(0)        # (n_envs, T)
        seeds = b2.get(EPISODE_SEED).reshape(*b2.shape, -1)[..., -1].tolist()   # (n_envs, T)
        done = b2.get(("next", "done")).reshape(*b2.shape, -1)[..., 0].tolist()
        self.steps += b2.numel()
        for e, (env_seeds, env_done) in enumerate(zip(seeds, done)):
            for t, (s, d) in enumerate(zip(env_seeds, env_done)):
                if s in self._wanted and s not in self.complete:
                    self._current.setdefault(s, []).append(b2[e, t])
                    if d:
                        self.complete[s] = self._current.pop(s)

    def drop_partial(self) -> int:
        """Forget the incomplete episodes (their worker is gone); how many there were."""
        n, self._current = len(self._current), {}
        return n

    @property
    def missing(self) -> list[int]:
        return [s for s in self.wanted if s not in self.complete]

    def episodes(self) -> list[list[TensorDictBase]]:
        """The complete episodes in the order of ``wanted``."""
        return [self.complete[s] for s in self.wanted if s in self.complete]


SPLITS = ("dev", "test")
# the traces' 10 Hz finger channels (episode_record, traces/ep_<seed>.npz): (steps, 16) rad each
FINGERS_CMD_10HZ = "fingers_cmd_10hz"   # the executed points' finger targets
FINGERS_10HZ = "fingers_10hz"           # the finger joints reached after each step


def evaluation_seeds(seed: int, trials: int, split: str = "dev") -> list[int]:
    """The world seeds of an evaluation's ``trials`` episodes: distinct, in [EPISODE_SEED_MIN, 2^31), drawn
    from (``split``, ``seed``) alone (not from the number of workers or the backend); the first n of a longer
    evaluation are the n of a shorter one.

    ``split``: ``"dev"`` (even world seeds: everything tuned or looked at while developing, the demo, the
    training-time simulation checks) or ``"test"`` (odd world seeds: only the final tables, ``reproduce.py
    --split test``). The two sets never share a world, whatever the seeds and trial counts."""
    if split not in SPLITS:
        raise ValueError(f"unknown evaluation split {split!r}; choices are {list(SPLITS)}")
    parity = SPLITS.index(split)
    rng = np.random.default_rng(np.random.SeedSequence([EVAL_SEED_TAG, parity, int(seed)]))
    out: list[int] = []
    while len(out) < trials:
        s = EPISODE_SEED_MIN + 2 * int(rng.integers(0, (2**31 - 1 - EPISODE_SEED_MIN) // 2)) + parity
        if s not in out:
            out.append(s)
    return out


EVAL_SEED_TAG = 0xE7A1   # keeps the evaluation's seed stream apart from other uses of the same small ints


def shares(seeds: list[int], workers: int) -> list[list[int]]:
    """Deal ``seeds`` to ``workers`` envs round-robin (env j: seeds j, j + W, ...), dropping empty shares."""
    return [seeds[j::workers] for j in range(min(workers, len(seeds)))]


def _load_checked(task: str, policy_dir: Path, video: bool):
    """The export, checked against the task's env before any episode: (policy, export config, env factory
    arguments). Refuses another task, observation set or action layout naming what differs."""
    from admitdiff.training.export import check_compatible, load_policy, read_export_config

    if not (policy_dir / "config.json").is_file():
        raise UserError(f"policy {policy_dir}: not a policy export (no config.json there); give the export folder "
                        "a training run wrote, <run_dir>/export")
    export_cfg = read_export_config(policy_dir)
    policy = load_policy(policy_dir)
    spec = policy.config.obs_spec()
    cams = tuple(c for c in keys.CAMERAS if keys.CAMERA_KEYS[c] in spec)
    image_size = int(spec[keys.CAMERA_KEYS[cams[0]]][-1]) if cams else 96
    record = ("global",) if video and "global" not in cams else ()
    env_cams = tuple(dict.fromkeys(cams + record))
    probe = _make_env(task, "admittance", policy.config.action_horizon, env_cams, image_size).base_env
    env_spec = {k: tuple(v.shape) for k, v in probe.observation_spec.items()}
    probe.close()
    try:
        check_compatible(export_cfg, task, env_spec)
    except ValueError as e:
        raise UserError(f"policy {policy_dir} cannot run on task {task!r}: {e}") from e
    return policy, export_cfg, (env_cams, image_size)


def _collect(env, module: ChunkPolicy, episodes: EpisodeAssembler, max_chunks: int, desc: str,
             progress: bool) -> None:
    """Run the collector until ``episodes`` has every wanted seed's episode."""
    from torchrl.collectors import Collector
    from tqdm import tqdm

    n_envs = max(1, env.batch_size.numel())
    # trust_policy: no probing forward pass; the module's only state is per row and reset by the env's own signal
    collector = Collector(env, module, frames_per_batch=n_envs * 4, total_frames=-1, trust_policy=True,
                          auto_register_policy_transforms=False)
    bar = tqdm(total=len(episodes.wanted), desc=desc, unit="ep", disable=not progress)
    try:
        for batch in collector:
            episodes.add(batch.clone())
            bar.update(len(episodes.complete) - bar.n)
            if not episodes.missing:
                break
            if episodes.steps > 20 * len(episodes.wanted) * max_chunks + 20 * n_envs * max_chunks:
                raise RuntimeError("evaluation did not finish its episodes (env never done?)")
    finally:
        bar.close()
        collector.shutdown()  # also closes the env
        if not env.is_closed:
            env.close()


def episode_record(ep: list[TensorDictBase], mode: str, task: str | None = None
                   ) -> tuple[dict, dict, list[np.ndarray] | None]:
    """One episode (its chunk steps) -> (metrics row, traces, video frames or None): the 500 Hz traces of
    ``TRACE_KEYS`` and the 10 Hz finger channels ``FINGERS_CMD_10HZ``, ``FINGERS_10HZ``. ``task`` names
    the steady pull's progress coordinate (``progress_index``; None: every post-transient contact sample)."""
    nxt = [s.get("next") for s in ep]
    valid = [n.get(CHUNK_VALID) for n in nxt]                        # (Ta,) each
    tr = {k: torch.cat([n.get(k)[n.get(TRACE_VALID)] for n in nxt]).numpy() for k in TRACE_KEYS}
    success = bool(nxt[-1].get(keys.SUCCESS)[valid[-1]][-1].reshape(-1)[0])
    steps = int(sum(int(v.sum()) for v in valid))
    lat = [float(s.get(LATENCY).reshape(-1)[0]) for s in ep]        # one forward pass per chunk
    limits = torch.cat([n.get(keys.TRACE_LIMITS)[v] for n, v in zip(nxt, valid)]).numpy()     # (steps, 4)
    points = torch.cat([s.get("action")[v] for s, v in zip(ep, valid)]).numpy()              # (steps, 28)
    obj = torch.cat([ep[0].get(keys.OBJECT_STATE)[-1:]] + [n.get(keys.OBJECT_STATE)[v] for n, v in zip(nxt, valid)])
    # 10 Hz finger channels beside the 500 Hz traces: the commanded targets and the joints reached after each step
    tr[FINGERS_CMD_10HZ] = points[:, keys.ACTION_FINGERS]
    tr[FINGERS_10HZ] = torch.cat([n.get(keys.FINGERS)[v] for n, v in zip(nxt, valid)]).numpy()
    m = episode_metrics(success=success, duration_s=steps * keys.POLICY_DT, force=tr[keys.TRACE_FORCE],
                        force_desired=tr[keys.TRACE_FORCE_DESIRED], pos=tr[keys.TRACE_POS], dt=keys.PHYSICS_DT,
                        latencies_s=lat, mode=mode, moving=moving_mask(task, obj.numpy()),
                        force_limited=limits[:, keys.LIMIT_NAMES.index("force_limited")],
                        points=points, chunk_len=valid[0].numel())
    terminated = bool(nxt[-1].get("terminated").reshape(-1)[0])
    row = {"seed": int(ep[0].get(EPISODE_SEED)[0].reshape(-1)[0]), **m.to_dict(),
           "task_progress": task_progress(task, obj[-1].numpy()),
           "outcome": episode_outcome(task, success, terminated)}
    frames = None
    if keys.IMAGE_GLOBAL in ep[0].keys():   # the reset image, then every executed step's
        imgs = [ep[0].get(keys.IMAGE_GLOBAL)[-1:]] + [n.get(keys.IMAGE_GLOBAL)[v] for n, v in zip(nxt, valid)]
        frames = [f.permute(1, 2, 0).numpy() for f in torch.cat(imgs)]
    return row, tr, frames


def record_metrics(rec, task: str, chunk_len: int) -> dict:
    """The metrics row of a scripted demonstration (``demos.base.EpisodeRecord`` of ``run_episode``) by the
    definitions of a policy's :func:`episode_record` (steady motion, force limit, hand-overs every
    ``chunk_len`` points), so the demonstrator is the reference on the same world seeds."""
    from admitdiff.demos.base import DEMO_POINT, TRACE_LIMITS

    s = rec.steps
    tr = {k: s[k].reshape(-1, 3) for k in (keys.TRACE_FORCE, keys.TRACE_FORCE_DESIRED, keys.TRACE_POS)}
    obj = s[keys.OBJECT_STATE]                                   # before each step; the last after-step repeated
    return episode_metrics(success=rec.success, duration_s=len(s[DEMO_POINT]) * keys.POLICY_DT,
                           force=tr[keys.TRACE_FORCE], force_desired=tr[keys.TRACE_FORCE_DESIRED],
                           pos=tr[keys.TRACE_POS], dt=keys.PHYSICS_DT,
                           moving=moving_mask(task, np.concatenate([obj, obj[-1:]])),
                           force_limited=s[TRACE_LIMITS][:, keys.LIMIT_NAMES.index("force_limited")],
                           points=s[DEMO_POINT], chunk_len=chunk_len).to_dict()


def episode_outcome(task: str | None, success: bool, terminated: bool) -> str:
    """How an episode ended (``keys.OUTCOMES``): ``success``; ``time-out`` (it ran to the time limit); else the
    env ended it on the task's own failure (``Task.failure_outcome``: draw's broken tip, insertion's jam;
    robosuite:wipe's early termination)."""
    if success:
        return "success"
    if not terminated:
        return "time-out"
    if task == "robosuite:wipe":
        return "early termination"
    from admitdiff.sim.tasks.base import task_class

    kind = task_class(task).failure_outcome if task in keys.TASKS else None
    if kind is None:
        raise RuntimeError(f"{task}: an episode ended without success before its time limit, but the task has no "
                           "failure outcome (Task.failure_outcome)")
    return kind


def moving_mask(task: str | None, object_state: np.ndarray, substeps: int = keys.SUBSTEPS) -> np.ndarray | None:
    """(steps * substeps,) bool: the 10 Hz steps of the STEADY motion of the task's progress coordinate
    (``object_state`` (steps + 1, D): the reset observation, then after every step), per substep: the steps in
    which it advanced by more than ``PROGRESS_EPS`` and by at least ``STEADY_RATE_FRACTION`` of the median
    advance of those steps (so the drawer creeping against its stop, or the first push while it starts, is not
    the steady pull); None for a task without one (the steady pull is then every post-transient contact
    sample)."""
    index = progress_index(task)
    if index is None:
        return None
    step = np.diff(np.asarray(object_state, np.float64)[:, index])
    moving = step > PROGRESS_EPS
    if moving.any():
        moving &= step >= STEADY_RATE_FRACTION * np.median(step[moving])
    return np.repeat(moving, substeps)


PROGRESS_EPS = 1e-5   # per 0.1 s step, in the coordinate's unit (m, rad): above the physics' creep at rest
STEADY_RATE_FRACTION = 0.5   # of the median advance per step: slower steps are a start or a stop, not steady


def _progress(task: str | None) -> tuple[int | None, bool]:
    """The task's declared progress (``Task.progress_index``, ``Task.progress_is_share``; robosuite's:
    ``robosuite_env.PROGRESS``): (object_state index or None, whether it is a share of discrete marks)."""
    if task is None or task not in keys.ALL_TASKS:
        return None, False
    if keys.is_robosuite(task):
        from admitdiff.envs.robosuite_env import PROGRESS

        return PROGRESS.get(task, (None, False))
    from admitdiff.sim.tasks.base import task_class

    cls = task_class(task)
    return cls.progress_index, cls.progress_is_share


def task_progress(task: str | None, object_state: np.ndarray) -> float:
    """How far the task got, read from ``object_state`` (D,) at the episode's end: drawer opening (m), door
    and robosuite:door hinge angle (rad), insertion depth (m), the share of the ink cells erased (wipe) or of
    the path's dots inked (draw), robosuite:wipe's share of its markers wiped; NaN for a task without one."""
    index, _ = _progress(task)
    return math.nan if index is None else float(np.asarray(object_state)[int(index)])


def progress_index(task: str | None) -> int | None:
    """The object_state index of the task's progress coordinate (increasing as the task is done), or None:
    drawer opening (m), door hinge angle (rad), insertion depth (m). Wipe and draw progress by discrete
    cells (erased / inked fraction), which says little about when the tool moves: None."""
    index, share = _progress(task)
    return None if index is None or share else int(index)


def set_execute_points(policy, n: int, name: str = "the policy") -> None:
    """Execute only the first ``n`` points of each chunk (To <= n <= the export's Ta): the policy's config is the
    one place Ta is read from (the env, ``ChunkPolicy``, the metrics). A bad ``n`` is a one-line UserError."""
    c = policy.config
    if not c.obs_horizon <= n <= c.action_horizon:
        raise UserError(f"--execute-points must lie in [To, Ta] = [{c.obs_horizon}, {c.action_horizon}] for "
                        f"{name}, got {n}")
    c.action_horizon = int(n)


def run_episodes(task: str, policy, mode: str, trials: int, workers: int = 1, seed: int = 0,
                 cameras: tuple[str, ...] = (), image_size: int = 96, num_steps: int | None = None,
                 progress: str | None = None, max_seconds: float | None = None, backend: str = "local",
                 address: str | None = None, report: dict | None = None, split: str = "dev",
                 chunk_options: dict | None = None,
                 admittance_overrides: dict | None = None) -> list[list[TensorDictBase]]:
    """``trials`` episodes of an in-memory ``AdmitDiffPolicy`` on ``task`` through the chunk env, on the world
    seeds ``evaluation_seeds(seed, trials, split)`` (dealt to the workers by ``shares``), each episode its list of
    chunk steps, in seed order. ``backend``: ``"local"`` (a collector over a ``ParallelEnv`` of ``workers`` envs,
    the policy batched over them) or ``"ray"`` (TorchRL's ``RayCollector``, one env and policy copy per Ray worker,
    ``evaluation.ray_backend``; ``address``: a running cluster, None starts a local one). Either gives an
    episode the same seed and the same sampler noise (``ChunkPolicy``). ``report``: filled with what the backend
    observed (``workers_lost``, ``episodes_rerun``). ``progress``: a progress-bar label, or None for no bar.
    ``chunk_options``: ``ChunkPolicy``'s execution options (``blend_points``, ``ensemble``, ``warm_start``,
    ``samples_per_chunk``, ``ensemble_taper``, ``finger_cutoff_hz``, ``pos_offset_m``; issue 23).
    ``admittance_overrides``: fields of the task's admittance config every env replaces (its protective limit)."""
    from torchrl.envs import ParallelEnv, SerialEnv

    ta = policy.config.action_horizon
    seeds = evaluation_seeds(seed, trials, split)
    factory = functools.partial(_make_env, task, mode, ta, cameras, image_size, max_seconds, admittance_overrides)
    seconds = probe_seconds(task) if max_seconds is None else max_seconds
    max_chunks = math.ceil(seconds / keys.POLICY_DT / ta) + 1
    episodes = EpisodeAssembler(seeds)
    if backend == "ray":
        from admitdiff.evaluation.ray_backend import collect_on_ray

        module = functools.partial(ChunkPolicy, policy=policy, seed=seed, num_steps=num_steps, **(chunk_options or {}))
        info = collect_on_ray(factory, module, episodes, workers, address, max_chunks, progress)
        if report is not None:
            report.update(info)
        return episodes.episodes()
    if backend != "local":
        raise ValueError(f"unknown backend {backend!r}; choices are ['local', 'ray']")
    fns = [functools.partial(factory, episode_seeds=tuple(share)) for share in shares(seeds, workers)]
    # workers that render start by spawn: a worker forked from a process that has made an EGL context (the
    # probe env of _load_checked, a video) hangs in its first render; low-dim workers fork (seconds faster)
    env = ParallelEnv(len(fns), fns, mp_start_method="spawn" if cameras else None) if len(fns) > 1 \
        else SerialEnv(1, fns)
    env.set_seed(EPISODE_SEED_MIN + 1000 * seed)    # the extra episodes after an env's share
    _collect(env, ChunkPolicy(policy=policy, seed=seed, num_steps=num_steps, **(chunk_options or {})), episodes, max_chunks,
             progress or "", progress is not None)
    return episodes.episodes()


def evaluate(task: str, policy_dir: str | Path, mode: str = "admittance", trials: int = 20, workers: int = 1,
             video: bool = False, out: str | Path | None = None, seed: int = 0, progress: bool = True,
             num_steps: int | None = None, max_seconds: float | None = None, backend: str = "local",
             address: str | None = None, split: str = "dev", dp_inference: str | None = None,
             execution: ChunkOptions | None = None, device: str = "cpu",
             admittance_overrides: dict | None = None) -> dict:
    """Evaluate an exported policy; returns the summary dict and writes the results folder.
    ``device``: where the policy runs (``"cuda"``: its batched forward passes on the GPU; the physics stays on
    the CPU workers; the sampler noise is drawn on the CPU either way, so both give the same episodes up to
    floating point).
    ``max_seconds``: the episodes' time limit (s; default the task's ``episode_seconds``). ``backend``,
    ``address``: see :func:`run_episodes`; ``split``: the evaluation seeds' set (:func:`evaluation_seeds`).
    ``num_steps`` / ``dp_inference``: sample a DDPM policy (DP) with that many steps / ``"ancestral"`` or
    ``"ddim"`` instead of its export's setting (the same network, another sampler). ``execution``: how chunks
    are executed (:class:`~admitdiff.evaluation.policy_module.ChunkOptions`, issue 23's options; None: the
    paper's execution, every option off); meta.json records them (``execution``). ``admittance_overrides``:
    fields of the task's admittance config to replace in every env (``{"force_limit_n": None}``: no protective
    limit); meta.json records the config that ran (``admittance``)."""
    _check_eval_args(task, trials, workers, split, video)
    admittance = effective_admittance(task, admittance_overrides)
    policy_dir = Path(policy_dir)
    torch_device = policy_device(device, backend)
    policy, export_cfg, (env_cams, image_size) = _load_checked(task, policy_dir, video)
    policy = policy.to(torch_device)
    chunk_options = _configure_sampling(policy, policy_dir, dp_inference, execution or ChunkOptions())
    ta = policy.config.action_horizon
    method = method_label(export_cfg, mode)
    run = Path(out) if out else Path("results") / f"{keys.task_slug(task)}_{method}"
    run.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    report: dict = {}
    episodes = run_episodes(task, policy, mode, trials, workers, seed, env_cams, image_size, num_steps,
                            f"eval {task}/{method}" if progress else None, max_seconds, backend, address, report, split,
                            chunk_options, admittance_overrides)
    wall = time.perf_counter() - t0
    n_envs = min(workers, trials)

    rows = _write_episodes(run, episodes, mode, task, n_videos=n_envs if video else 0)
    summary = summarize(rows)
    summary.update({"task": task, "method": method, "mode": mode, "wall_s": round(wall, 1)})
    atomic_write_json(run / "summary.json", summary)
    atomic_write_json(run / "meta.json", {
        "task": task, "method": method, "mode": mode, "policy": str(policy_dir.resolve()), "trials": trials,
        "workers": workers, "seed": seed, "split": split, "episode_seeds": [r["seed"] for r in rows],
        "commit": _git_commit(),
        "episode_seconds": probe_seconds(task) if max_seconds is None else max_seconds,
        "wall_s": round(wall, 1), "action_horizon": ta, "backend": backend, **report,
        "execution": {"execute_points": ta,
                      "export_action_horizon": export_cfg.get("policy_config", {}).get("action_horizon"), **chunk_options},
        "admittance": admittance, "admittance_overrides": dict(admittance_overrides or {}),
        "sampler": {"kind": policy.config.sampler, "num_steps": num_steps,
                    "ddpm": dataclasses.asdict(policy.config.ddpm)},
        "policy_batch": n_envs if backend == "local" else 1, "device": str(torch_device),
        "device_name": torch.cuda.get_device_name(torch_device) if torch_device.type == "cuda" else "cpu",
        "latency": "wall time of one batched forward pass over the workers' observations" if backend == "local"
        else "wall time of one forward pass on a Ray worker (its own env's observation)",
        "policy_config": export_cfg, "torch": torch.__version__})
    return summary


def _check_eval_args(task: str, trials: int, workers: int, split: str, video: bool) -> None:
    """The user's one-line errors of :func:`evaluate`, before anything loads."""
    if task not in keys.ALL_TASKS:
        raise UserError(f"unknown task {task!r}; choices are {list(keys.ALL_TASKS)}")
    if trials < 1 or workers < 1:
        raise UserError(f"trials and workers must be >= 1, got {trials} and {workers}")
    if split not in SPLITS:
        raise UserError(f"unknown evaluation split {split!r}; choices are {list(SPLITS)}")
    if video and keys.is_robosuite(task):
        raise UserError(f"video: {task} runs without cameras here (robosuite tasks are low-dimensional)")


def _configure_sampling(policy, policy_dir: Path, dp_inference: str | None, execution: ChunkOptions) -> dict:
    """Set ``policy``'s DDPM inference (``dp_inference``) and executed points (``execution.execute_points``) in
    place and return the ChunkPolicy keyword arguments of ``execution``, checked by building one (a bad option
    is the user's one-line error, before any episode)."""
    if dp_inference is not None:
        if policy.config.sampler != "ddpm":
            raise UserError(f"--dp-inference: {policy_dir} samples with {policy.config.sampler!r}, not DDPM")
        policy.config.ddpm = dataclasses.replace(policy.config.ddpm, inference=dp_inference)
    if execution.execute_points is not None:
        set_execute_points(policy, execution.execute_points, str(policy_dir))
    chunk_options = execution.module_kwargs()
    try:
        ChunkPolicy(policy=policy, **chunk_options)
    except ValueError as e:
        raise UserError(f"eval: {e}") from None
    return chunk_options


def _write_episodes(run: Path, episodes: list, mode: str, task: str, n_videos: int) -> list[dict]:
    """Write each episode's 500 Hz traces (``traces/ep_<seed>.npz``), an mp4 of the first ``n_videos`` that have
    frames, and ``episodes.csv``; return the per-episode rows."""
    rows = []
    for i, ep in enumerate(episodes):
        row, tr, frames = episode_record(ep, mode, task)
        rows.append(row)
        write_traces(run / "traces" / f"ep_{row['seed']}.npz", keys.PHYSICS_DT, force=tr[keys.TRACE_FORCE],
                     force_d=tr[keys.TRACE_FORCE_DESIRED], pos=tr[keys.TRACE_POS], pos_d=tr[keys.TRACE_POS_DESIRED],
                     pos_cmd=tr[keys.TRACE_POS_CMD], fingers_cmd_10hz=tr[FINGERS_CMD_10HZ],
                     fingers_10hz=tr[FINGERS_10HZ])
        if i < n_videos and frames is not None:
            _write_mp4(run / "videos" / f"ep_{row['seed']}.mp4", frames)
    write_episodes_csv(run / "episodes.csv", rows)
    return rows


def effective_admittance(task: str, overrides: Mapping[str, Any] | None) -> dict:
    """The task's admittance config (``conf/task/<task>.yaml``) with ``overrides``, validated (a bad field is a
    one-line UserError naming it), as the plain dict meta.json records."""
    from admitdiff.control.admittance import AdmittanceConfig
    from admitdiff.envs import task_config

    merged = AdmittanceConfig.merged(task_config(task).admittance, overrides)
    try:
        AdmittanceConfig.from_dict(merged)
    except ValueError as e:
        raise UserError(f"eval: {e}") from None
    return merged


def policy_device(device: str, backend: str) -> torch.device:
    """``--device`` checked: a device torch knows and has here; a GPU only with the local backend. ``"auto"``: the
    GPU when there is one and the backend is local, else the CPU."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() and backend == "local" else "cpu"
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise UserError(f"--device {device!r}: not a torch device (cpu, cuda, cuda:1, ...)") from None
    if dev.type != "cpu" and backend != "local":
        raise UserError(f"--device {device}: the {backend} backend runs one policy copy per worker on its CPU; "
                        "use --backend local for GPU inference")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UserError(f"--device {device}: no CUDA device here (torch.cuda.is_available() is False)")
    return dev


def probe_seconds(task: str) -> float:
    """The task's episode time limit (s), from its YAML."""
    from admitdiff.envs import task_config

    return float(task_config(task).episode_seconds)


def _write_mp4(path: Path, frames: list[np.ndarray], fps: int = 10) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.mp4")
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=1, quality=7) as w:
        for f in frames:
            w.append_data(np.ascontiguousarray(f))
    tmp.replace(path)
