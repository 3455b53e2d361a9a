"""``admitdiff eval``: run an exported policy through the task env with a TorchRL collector, write results.

- The env is ``envs.make_env(task, mode)`` (10 Hz steps, 500 Hz admittance or position execution inside),
  with ``InitTracker`` so the policy knows when an env was reset; ``workers > 1`` runs a ``ParallelEnv``.
- The policy is the SAME facade as in training (``models.policy.AdmitDiffPolicy.select_action``): an
  observation queue of To = 2 and an action queue of Ta = 8, one facade state per env.
- Episodes are counted per env: each env runs ``ceil(trials / workers)`` episodes and the first ones of
  each are kept, so short episodes (quick successes, early failures) cannot crowd out long ones.
- World seeds are drawn by each env from ``seed`` (>= ``EPISODE_SEED_MIN``), disjoint from the
  demonstration seeds, and recorded per episode.
- Per episode: success, duration, contact-force mean/std/peak, force-tracking RMSE (admittance mode),
  jerk, policy latency (``evaluation.metrics``). Written to ``results/<run>/`` (``evaluation.results``).
"""

from __future__ import annotations

import copy
import functools
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from admitdiff import keys
from admitdiff.errors import UserError
from admitdiff.envs.base import EPISODE_SEED, EPISODE_SEED_MIN, TRACE_KEYS
from admitdiff.evaluation.metrics import episode_metrics
from admitdiff.evaluation.results import atomic_write_json, summarize, write_episodes_csv, write_traces

LATENCY = "policy_latency_s"


class FacadePolicy(TensorDictModuleBase):
    """TensorDict policy over ``n_envs`` independent facade states of one ``AdmitDiffPolicy``.

    Reads the policy's observation keys (batch (n_envs,) or unbatched), resets the facade of every env
    whose ``is_init`` is set, writes ``action`` (28,) per env and the inference latency (s) of the calls
    that predicted a new chunk (NaN for the calls served from the action queue).
    """

    def __init__(self, policy, n_envs: int, seed: int = 0):
        super().__init__()
        self.policy = policy.eval()
        self.obs_keys = list(policy.config.obs_spec())
        self.in_keys = self.obs_keys + ["is_init"]
        self.out_keys = ["action", LATENCY]
        # shallow copies share the network; each gets its own queues on reset()
        self.facades = [copy.copy(policy) for _ in range(n_envs)]
        for f in self.facades:
            f.reset()
        self.generator = torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        batched = td.batch_dims > 0
        n = td.batch_size[0] if batched else 1
        actions, lat = [], []
        for b in range(n):
            sub = td[b] if batched else td
            if bool(sub.get("is_init").reshape(-1)[0]):
                self.facades[b].reset()
            obs = {k: sub.get(k) for k in self.obs_keys}
            infers = not self.facades[b]._action_queue  # this call predicts a new chunk
            t0 = time.perf_counter()
            a = self.facades[b].select_action(obs, self.generator)
            lat.append(time.perf_counter() - t0 if infers else float("nan"))
            actions.append(a.to(torch.float64))
        if batched:
            td.set("action", torch.stack(actions))
            td.set(LATENCY, torch.tensor(lat, dtype=torch.float64).view(n, 1))
        else:
            td.set("action", actions[0])
            td.set(LATENCY, torch.tensor([lat[0]], dtype=torch.float64))
        return td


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


def _make_env(task: str, mode: str, cameras: tuple[str, ...], image_size: int):
    from torchrl.envs import InitTracker, TransformedEnv

    from admitdiff.envs import make_env

    env = make_env(task, mode=mode, low_dim=not cameras, cameras=cameras or None, image_size=image_size)
    return TransformedEnv(env, InitTracker())


def _episodes_from_batches(batches: list[TensorDictBase], n_envs: int, quota: int) -> list[list[dict]]:
    """Split collected steps into whole episodes per env (in order), up to ``quota`` per env."""
    per_env: list[list[dict]] = [[] for _ in range(n_envs)]
    current: list[list[TensorDictBase]] = [[] for _ in range(n_envs)]
    for batch in batches:  # (n_envs, T) or (T,)
        b2 = batch if batch.batch_dims == 2 else batch.unsqueeze(0)
        for e in range(n_envs):
            for t in range(b2.shape[1]):
                step = b2[e, t]
                current[e].append(step)
                if bool(step.get(("next", "done")).reshape(-1)[0]):
                    if len(per_env[e]) < quota:
                        per_env[e].append(current[e])
                    current[e] = []
    return per_env


def _episode_done_counts(batches, n_envs) -> list[int]:
    counts = [0] * n_envs
    for batch in batches:
        d = batch.get(("next", "done"))
        d = d if batch.batch_dims == 2 else d.unsqueeze(0)
        for e in range(n_envs):
            counts[e] += int(d[e].sum())
    return counts


def evaluate(task: str, policy_dir: str | Path, mode: str = "admittance", trials: int = 20, workers: int = 1,
             video: bool = False, out: str | Path | None = None, seed: int = 0, progress: bool = True,
             num_steps: int | None = None) -> dict:
    """Evaluate an exported policy; returns the summary dict and writes the results folder."""
    from torchrl.collectors import Collector
    from torchrl.envs import ParallelEnv, SerialEnv
    from tqdm import tqdm

    from admitdiff.training.export import check_compatible, load_policy, read_export_config

    if task not in keys.TASKS:
        raise UserError(f"unknown task {task!r}; choices are {list(keys.TASKS)}")
    if trials < 1 or workers < 1:
        raise UserError(f"trials and workers must be >= 1, got {trials} and {workers}")
    policy_dir = Path(policy_dir)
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
    factory = functools.partial(_make_env, task, mode, env_cams, image_size)
    probe = factory()
    env_spec = {k: tuple(v.shape) for k, v in probe.observation_spec.items()}
    probe.close()
    try:  # refuses another task, observation set or action layout, before any episode or results folder
        check_compatible(export_cfg, task, env_spec)
    except ValueError as e:
        raise UserError(f"policy {policy_dir} cannot run on task {task!r}: {e}") from e
    method = method_label(export_cfg, mode)
    run = Path(out) if out else Path("results") / f"{task}_{method}"
    run.mkdir(parents=True, exist_ok=True)

    n_envs = workers
    env = ParallelEnv(n_envs, factory) if n_envs > 1 else SerialEnv(1, factory)
    env.set_seed(EPISODE_SEED_MIN + 1000 * seed)
    quota = math.ceil(trials / n_envs)
    fpolicy = FacadePolicy(policy, n_envs, seed=seed)
    max_steps = int(round(probe_seconds(task) / keys.POLICY_DT)) + 1
    collector = Collector(env, fpolicy, frames_per_batch=n_envs * 10, total_frames=-1)
    t0 = time.perf_counter()
    batches: list[TensorDictBase] = []
    bar = tqdm(total=quota * n_envs, desc=f"eval {task}/{method}", unit="ep", disable=not progress)
    done_prev = 0
    try:
        for batch in collector:
            batches.append(batch.clone())
            counts = _episode_done_counts(batches, n_envs)
            done_now = sum(min(c, quota) for c in counts)
            bar.update(done_now - done_prev)
            done_prev = done_now
            if all(c >= quota for c in counts):
                break
            if sum(b.numel() for b in batches) > 20 * quota * n_envs * max_steps:
                raise RuntimeError("evaluation did not finish its episodes (env never done?)")
    finally:
        bar.close()
        collector.shutdown()  # also closes the env
        if not env.is_closed:
            env.close()
    wall = time.perf_counter() - t0
    episodes = [ep for env_eps in _episodes_from_batches(batches, n_envs, quota) for ep in env_eps][:trials]

    rows = []
    dt = keys.PHYSICS_DT
    for i, ep in enumerate(episodes):
        nxt = [s.get("next") for s in ep]
        ep_seed = int(ep[0].get(EPISODE_SEED).reshape(-1)[0])
        tr = {k: torch.cat([n.get(k) for n in nxt]).numpy() for k in TRACE_KEYS}
        success = bool(nxt[-1].get(keys.SUCCESS).reshape(-1)[0])
        lat = [x for x in (float(s.get(LATENCY).reshape(-1)[0]) for s in ep) if x == x]  # chunk inferences only
        m = episode_metrics(success=success, duration_s=len(ep) * keys.POLICY_DT, force=tr[keys.TRACE_FORCE],
                            force_desired=tr[keys.TRACE_FORCE_DESIRED], pos=tr[keys.TRACE_POS], dt=dt,
                            latencies_s=lat, mode=mode)
        rows.append({"seed": ep_seed, **m.to_dict()})
        write_traces(run / "traces" / f"ep_{ep_seed}.npz", dt, force=tr[keys.TRACE_FORCE],
                     force_d=tr[keys.TRACE_FORCE_DESIRED], pos=tr[keys.TRACE_POS], pos_d=tr[keys.TRACE_POS_DESIRED],
                     pos_cmd=tr[keys.TRACE_POS_CMD])
        if video and i < n_envs:
            frames = [s.get(keys.IMAGE_GLOBAL).permute(1, 2, 0).numpy() for s in ep]
            _write_mp4(run / "videos" / f"ep_{ep_seed}.mp4", frames)
    write_episodes_csv(run / "episodes.csv", rows)
    summary = summarize(rows)
    summary.update({"task": task, "method": method, "mode": mode, "wall_s": round(wall, 1)})
    atomic_write_json(run / "summary.json", summary)
    atomic_write_json(run / "meta.json", {
        "task": task, "method": method, "mode": mode, "policy": str(policy_dir.resolve()), "trials": trials,
        "workers": workers, "seed": seed, "episode_seeds": [r["seed"] for r in rows], "commit": _git_commit(),
        "wall_s": round(wall, 1), "policy_config": export_cfg, "torch": torch.__version__})
    return summary


def probe_seconds(task: str) -> float:
    from admitdiff.sim.tasks.base import TaskConfig

    return float(TaskConfig.load(task).episode_seconds)


def _write_mp4(path: Path, frames: list[np.ndarray], fps: int = 10) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.mp4")
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=1, quality=7) as w:
        for f in frames:
            w.append_data(np.ascontiguousarray(f))
    tmp.replace(path)
