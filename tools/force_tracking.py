"""Issue 23: where the executed command departs from the demonstrated one. Prints JSON.

    python tools/force_tracking.py [--export NAME=DIR ...] [--task drawer] [--seeds 0 1 2]
                                   [--samples 8] [--windows 4] [--mode admittance]

For every export (e.g. admitdiff_student=runs/drawer/admitdiff_student/export), on the given DEMONSTRATION
world seeds (a demonstration seed replayed in the evaluation env with ``seed_next_episode``):

- ``episodes``: the per-episode metrics of ``evaluation.metrics`` (all-contact and steady-pull RMSE, chatter,
  force-limit hits, chunk hand-over steps of p_d and F_d in contact) for the policy and, as the reference, the
  scripted demonstrator on the same seeds (its hand-overs counted at the export's Ta: it has none, so its
  "hand-over" and "inside" steps are the same statistic);
- ``handover``: per axis, at the first point of every chunk executed in contact, the p_d step from the
  previous point (mm), the F_d step (N), and the offset of the new p_d from the pose reached at that moment
  (mm): the demonstrator's commanded p_d against its reached pose at the same cadence;
- ``vs_demo``: over the steady pull, each policy step against the demonstration step of the same seed with
  the nearest task progress (drawer opening): mean |difference| per axis of p_d (mm), F_d (N), reached pose (mm);
  and, signed (policy - demonstrator), the reached pose's mean offset (mm) and the finger targets' (rad, per
  joint and per finger): where the policy holds the bar;
- ``alignment``: the demonstrations' label is the observation after its step (pose, wrench: max differences),
  the policy's window ends at the pose the chunk starts from, and the share of the wrench components the
  policy saw in contact that fall outside the normalizer's clip (``force_obs_clip``);
- ``sampler``: for ``--windows`` observation windows of the demonstration's steady pull (seed 0), ``--samples``
  chunks each with fresh noise: the std over samples of the executed p_d (mm) and F_d (N) per axis, and the
  mean's distance to the demonstration's labels; a wide spread makes consecutive chunks disagree.

``--blend n`` runs the policies with ``ChunkPolicy(blend_points=n)`` (the cross-fade of issue 23's candidates),
``--ensemble m`` with ACT's temporal ensembling, ``--execute-points n`` with the first n points of each chunk.

Small by design (a few seeds, one worker): it is a measurement, not the evaluation.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from admitdiff import keys  # noqa: E402
from admitdiff.evaluation.metrics import steady_mask  # noqa: E402
from admitdiff.evaluation.rollout import (PROGRESS_EPS, episode_record, moving_mask, progress_index,  # noqa: E402
                                          record_metrics, set_execute_points)

N_SUB = keys.SUBSTEPS
DT = keys.PHYSICS_DT


def _r(x, nd=4):
    """JSON-ready rounding (NaN -> None)."""
    if isinstance(x, dict):
        return {k: _r(v, nd) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_r(v, nd) for v in x]
    if isinstance(x, (float, np.floating)):
        return round(float(x), nd) if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


# ---- the demonstrator on its own seeds ------------------------------------------------------------------
def demo_episode(task: str, seed: int) -> dict:
    """The demonstrator's record as flat arrays: points (T, 28), 500 Hz traces (T * 50, 3), reached pose and
    progress after every step, the observation windows' source."""
    from admitdiff.demos.base import DEMO_POINT, TRACE_LIMITS, run_episode

    rec = run_episode(task, seed)
    s = rec.steps
    tr = {k: s[k].reshape(-1, 3) for k in (keys.TRACE_FORCE, keys.TRACE_FORCE_DESIRED, keys.TRACE_POS,
                                          keys.TRACE_POS_DESIRED)}
    after_pos = s[keys.ACTION][:, keys.ACTION_POS]            # the label: pose reached after the step
    idx = progress_index(task)
    obj = s[keys.OBJECT_STATE]                                # before each step; the last after-step is missing
    prog_after = np.concatenate([obj[1:, idx], obj[-1:, idx]]) if idx is not None else None
    return {"rec": rec, "points": s[DEMO_POINT], "tr": tr, "before_pos": s[keys.EE_POS], "after_pos": after_pos,
            "progress": prog_after, "limits": s[TRACE_LIMITS], "success": rec.success,
            "object_state": np.concatenate([obj, obj[-1:]])}


def demo_metrics(d: dict, task: str, ta: int) -> dict:
    return record_metrics(d["rec"], task, ta)


# ---- the policy on the same seeds ------------------------------------------------------------------------
def policy_episode(task: str, policy, seed: int, mode: str, sample_seed: int = 0, **chunk_options) -> dict:
    """One episode of ``policy`` in the evaluation env on world ``seed`` (a demonstration's)."""
    from admitdiff.envs import make_env
    from admitdiff.evaluation.policy_module import ChunkPolicy

    ta = policy.config.action_horizon
    env = make_env(task, mode=mode, action_horizon=ta, low_dim=True)
    module = ChunkPolicy(policy=policy, seed=sample_seed, **chunk_options)
    env.base_env.seed_next_episode(seed)
    max_chunks = math.ceil(env.base_env.max_steps / ta) + 1
    roll = env.rollout(max_chunks, module, break_when_any_done=True, auto_reset=True)
    env.close()
    ep = [roll[i] for i in range(roll.shape[0])]
    row, tr, _ = episode_record(ep, mode, task)
    nxt = [s.get("next") for s in ep]
    valid = [n.get("chunk_valid") for n in nxt]
    points = torch.cat([s.get("action")[v] for s, v in zip(ep, valid)]).numpy()
    after_pos = torch.cat([n.get(keys.EE_POS)[v] for n, v in zip(nxt, valid)]).numpy()
    obj = torch.cat([n.get(keys.OBJECT_STATE)[v] for n, v in zip(nxt, valid)]).numpy()
    wrench = torch.cat([n.get(keys.WRENCH)[v] for n, v in zip(nxt, valid)])
    # the window the policy read for each chunk ends at the pose reached when the chunk starts
    win_end = np.stack([s.get(keys.EE_POS)[-1].numpy() for s in ep])
    start_pos = np.concatenate([ep[0].get(keys.EE_POS)[-1:].numpy(), after_pos[:-1]])
    idx = progress_index(task)
    return {"row": row, "points": points, "tr": tr, "after_pos": after_pos, "before_pos": start_pos,
            "progress": obj[:, idx] if idx is not None else None, "wrench": wrench,
            "window_gap_m": float(np.abs(win_end - start_pos[::ta][: len(win_end)]).max())}


# ---- comparisons --------------------------------------------------------------------------------------
def handover_table(ep: dict, ta: int) -> dict:
    """Per axis at chunk starts in contact: mean |p_d step| (mm), mean |F_d step| (N), mean |p_d - reached| (mm),
    and the same inside chunks."""
    pts, f = ep["points"], ep["tr"][keys.TRACE_FORCE]
    contact = (np.linalg.norm(f, axis=1) > 1.0)[: len(pts) * N_SUB].reshape(len(pts), -1).any(axis=1)
    j = np.arange(1, len(pts))
    dp = np.abs(np.diff(pts[:, keys.ACTION_POS], axis=0)) * 1e3
    dfd = np.abs(np.diff(pts[:, keys.ACTION_FORCE], axis=0))
    off = np.abs(pts[1:, keys.ACTION_POS] - ep["before_pos"][1:]) * 1e3   # new point vs pose at its start
    out = {}
    for name, sel in (("handover", contact[1:] & (j % ta == 0)), ("inside", contact[1:] & (j % ta != 0))):
        out[name] = {"n": int(sel.sum()), "pd_step_mm": dp[sel].mean(0) if sel.any() else [math.nan] * 3,
                     "fd_step_n": dfd[sel].mean(0) if sel.any() else [math.nan] * 3,
                     "pd_minus_reached_mm": off[sel].mean(0) if sel.any() else [math.nan] * 3}
    return out


def versus_demo(pol: dict, demo: dict, task: str) -> dict:
    """Steady-pull policy steps against the demonstration step of nearest progress (same seed)."""
    if pol["progress"] is None:
        return {}
    def steady_steps(ep):
        m = steady_mask(ep["tr"][keys.TRACE_FORCE], DT)[: len(ep["points"]) * N_SUB]
        moving = np.diff(np.concatenate([[ep["progress"][0]], ep["progress"]])) > PROGRESS_EPS
        return np.flatnonzero(m.reshape(len(ep["points"]), -1).any(axis=1) & moving)

    ps, ds = steady_steps(pol), steady_steps(demo)
    if not len(ps) or not len(ds):
        return {"n": 0}
    near = ds[np.abs(demo["progress"][ds][None, :] - pol["progress"][ps][:, None]).argmin(axis=1)]
    diff = lambda a, b: np.abs(a[ps] - b[near]).mean(0)  # noqa: E731
    signed = lambda a, b: (a[ps] - b[near]).mean(0)  # noqa: E731
    fingers = signed(pol["points"][:, keys.ACTION_FINGERS], demo["points"][:, keys.ACTION_FINGERS])   # (16,) rad
    return {"n": int(len(ps)),
            "pd_mm": diff(pol["points"][:, keys.ACTION_POS], demo["points"][:, keys.ACTION_POS]) * 1e3,
            "fd_n": diff(pol["points"][:, keys.ACTION_FORCE], demo["points"][:, keys.ACTION_FORCE]),
            "reached_mm": diff(pol["after_pos"], demo["after_pos"]) * 1e3,
            # where the policy holds the bar: the reached pose's mean offset from the demonstrator's (world, mm)
            # and its finger targets' mean offset (rad, policy - demo; + closes a flexion joint), per joint
            # in keys.FINGER_JOINTS order and as each finger's mean
            "reached_signed_mm": signed(pol["after_pos"], demo["after_pos"]) * 1e3,
            "finger_target_signed_rad": fingers,
            "finger_target_signed_by_finger_rad": dict(zip(keys.FINGERTIPS,
                                                           fingers.reshape(len(keys.FINGERTIPS), -1).mean(1))),
            "policy_fd_mean_n": pol["points"][ps][:, keys.ACTION_FORCE].mean(0),
            "demo_fd_mean_n": demo["points"][ds][:, keys.ACTION_FORCE].mean(0)}


def alignment(demo: dict, pols: list[dict], policy) -> dict:
    s = demo["rec"].steps
    lab = s[keys.ACTION]
    clip = policy.config.force_obs_clip
    out = {"label_pos_vs_next_obs_m": float(np.abs(lab[:-1, keys.ACTION_POS] - s[keys.EE_POS][1:]).max()),
           "label_force_vs_next_obs_n": float(np.abs(lab[:-1, keys.ACTION_FORCE] - s[keys.WRENCH][1:, :3]).max()),
           "label_pos_vs_same_obs_m": float(np.abs(lab[:, keys.ACTION_POS] - s[keys.EE_POS]).max()),
           "policy_window_end_vs_chunk_start_m": max(p["window_gap_m"] for p in pols)}
    if keys.WRENCH in policy.config.obs_spec() and clip is not None:
        def outside(w) -> float:   # share of normalized wrench components the policy's clip saturates
            n = policy.normalizer.normalize(keys.WRENCH, torch.as_tensor(w)[None].to(policy._dtype))[0]
            return float((n.abs() > clip).float().mean())

        out["wrench_obs_outside_clip_fraction"] = outside(torch.cat([p["wrench"] for p in pols]))
        out["demo_wrench_outside_clip_fraction"] = outside(s[keys.WRENCH])
    return out


def sampler_spread(policy, demo: dict, task: str, n_windows: int, n_samples: int, num_steps=None) -> dict:
    """Chunks drawn repeatedly for the same observation windows of the demonstration's steady pull."""
    s = demo["rec"].steps
    to, ta = policy.config.obs_horizon, policy.config.action_horizon
    m = steady_mask(demo["tr"][keys.TRACE_FORCE], DT, moving_mask(task, demo["object_state"]))
    steps = np.flatnonzero(m.reshape(-1, N_SUB).any(axis=1))
    steps = steps[(steps >= to - 1) & (steps + ta <= len(s[keys.ACTION]))]
    if not len(steps):
        return {"n_windows": 0}
    chosen = steps[np.linspace(0, len(steps) - 1, n_windows).round().astype(int)]
    gen = torch.Generator().manual_seed(0)
    std_p, std_f, bias_p, bias_f, zigzag, zigzag_lab = [], [], [], [], [], []
    for t in chosen:
        win = {k: torch.as_tensor(s[k][t - to + 1:t + 1], dtype=torch.float64)[None].repeat(n_samples, 1, 1)
               for k in policy.config.obs_spec()}
        chunk = policy.predict_chunk(win, gen, num_steps).double().numpy()                        # (S, Tp, 28)
        pts = chunk[:, to - 1:to - 1 + ta]                                                         # (S, Ta, 28)
        lab = s[keys.ACTION][t:t + ta]
        # zigzag of the predicted p_d along the chunk (its points from the current step): mean |second
        # difference| / 4 (mm), the amplitude A of a period-2 +-A alternation, zero for a constant-velocity motion;
        # the demonstration's labels over the same steps as the reference
        fut, lab_fut = chunk[:, to - 1:, keys.ACTION_POS], s[keys.ACTION][t:t + chunk.shape[1] - to + 1, keys.ACTION_POS]
        zigzag.append(np.abs(np.diff(fut, 2, axis=1)).mean((0, 1)) / 4 * 1e3)
        zigzag_lab.append(np.abs(np.diff(lab_fut, 2, axis=0)).mean(0) / 4 * 1e3)
        std_p.append(pts[..., keys.ACTION_POS].std(0).mean(0) * 1e3)
        std_f.append(pts[..., keys.ACTION_FORCE].std(0).mean(0))
        bias_p.append(np.abs(pts[..., keys.ACTION_POS].mean(0) - lab[:, keys.ACTION_POS]).mean(0) * 1e3)
        bias_f.append(np.abs(pts[..., keys.ACTION_FORCE].mean(0) - lab[:, keys.ACTION_FORCE]).mean(0))
    return {"n_windows": int(len(chosen)), "n_samples": n_samples, "sampler": policy.config.sampler,
            "network_evaluations": policy.num_network_evaluations(num_steps),
            "pd_std_mm": np.mean(std_p, 0), "fd_std_n": np.mean(std_f, 0),
            "pd_mean_minus_label_mm": np.mean(bias_p, 0), "fd_mean_minus_label_n": np.mean(bias_f, 0),
            "pd_zigzag_mm": np.mean(zigzag, 0), "label_pd_zigzag_mm": np.mean(zigzag_lab, 0)}


def plot_tracking(path: Path, demo: dict, pols: dict[str, dict], ta: int) -> None:
    """Measured F and F_d (world, N) per axis over time: the demonstrator and each policy on one seed, with the
    policy's chunk hand-overs marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [("demonstrator", demo)] + list(pols.items())
    fig, axes = plt.subplots(3, len(rows), figsize=(4.2 * len(rows), 6.5), sharey="row", squeeze=False)
    for c, (name, ep) in enumerate(rows):
        f, fd = ep["tr"][keys.TRACE_FORCE], ep["tr"][keys.TRACE_FORCE_DESIRED]
        t = np.arange(len(f)) * DT
        for i in range(3):
            ax = axes[i, c]
            ax.plot(t, f[:, i], lw=0.8, label="measured F")
            ax.plot(t, fd[:, i], lw=1.0, label="F_d (500 Hz)")
            if name != "demonstrator":
                for h in np.arange(ta, len(ep["points"]), ta) * keys.POLICY_DT:
                    ax.axvline(h, color="0.85", lw=0.5, zorder=0)
            ax.set_ylabel(f"F_{'xyz'[i]} (N)") if c == 0 else None
        axes[0, c].set_title(name, fontsize=9)
        axes[-1, c].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Drawer: measured vs desired force (world, by the environment on the hand); grey: hand-overs")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _mean_nested(ds: list[dict]) -> dict:
    """Seed-mean of same-shaped nested dicts of numbers / per-axis lists (counts summed, NaN ignored)."""
    out = {}
    for k, v in ds[0].items():
        vals = [d[k] for d in ds if k in d]
        if isinstance(v, dict):
            out[k] = _mean_nested(vals)
        elif k in ("n",):
            out[k] = int(sum(vals))
        else:
            a = np.asarray(vals, dtype=np.float64)
            out[k] = np.nanmean(a, axis=0) if np.isfinite(a).any() else a[0] * math.nan
    return out


def _mean_rows(rows: list[dict]) -> dict:
    keys_ = [k for k in rows[0] if isinstance(rows[0][k], (int, float, bool))]
    with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("ignore", RuntimeWarning)   # all-NaN columns stay NaN
        return {k: float(np.nanmean([float(r[k]) for r in rows])) for k in keys_}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--export", action="append", default=[],
                    help="NAME=DIR of a policy export (none: the demonstrator alone, e.g. over --seeds 0 .. 49)")
    ap.add_argument("--task", default="drawer")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="demonstration world seeds")
    ap.add_argument("--mode", default="admittance")
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--windows", type=int, default=4)
    ap.add_argument("--blend", type=int, default=0, help="ChunkPolicy(blend_points=...) for every export")
    ap.add_argument("--ensemble", type=float, default=None, help="ChunkPolicy(ensemble=...): ACT's temporal ensembling")
    ap.add_argument("--execute-points", type=int, default=None,
                    help="execute the first N points of every chunk (eval --execute-points)")
    ap.add_argument("--plot", type=Path, help="PNG: F and F_d over time, demonstrator and policies, first seed")
    args = ap.parse_args(argv)
    from admitdiff.training.export import load_policy

    torch.set_num_threads(1)
    exports = dict(e.split("=", 1) for e in args.export)
    demos = {s: demo_episode(args.task, s) for s in args.seeds}
    from admitdiff.evaluation.rollout import _git_commit

    out = {"commit": _git_commit(), "task": args.task, "seeds": args.seeds, "mode": args.mode, "blend_points": args.blend,
           "ensemble": args.ensemble, "execute_points": args.execute_points, "demonstrator": {}, "policies": {}}
    ta0, first = None, {}
    for name, path in exports.items():
        policy = load_policy(path)
        if args.execute_points is not None:
            set_execute_points(policy, args.execute_points, path)   # as admitdiff eval --execute-points
        ta = ta0 = policy.config.action_horizon
        pols = {s: policy_episode(args.task, policy, s, args.mode, blend_points=args.blend, ensemble=args.ensemble)
                for s in args.seeds}
        first[name] = pols[args.seeds[0]]
        out["policies"][name] = {
            "export": str(path), "action_horizon": ta, "obs_horizon": policy.config.obs_horizon,
            "episodes": _mean_rows([p["row"] for p in pols.values()]),
            "successes": int(sum(bool(p["row"]["success"]) for p in pols.values())),
            "handover": _mean_nested([handover_table(p, ta) for p in pols.values()]),
            "vs_demo": _mean_nested([v for s in args.seeds if (v := versus_demo(pols[s], demos[s], args.task)).get("n")]
                                    or [{"n": 0}]),
            "alignment": alignment(demos[args.seeds[0]], list(pols.values()), policy),
            "sampler": sampler_spread(policy, demos[args.seeds[0]], args.task, args.windows, args.samples)}
    ta0 = ta0 or 8
    out["demonstrator"] = {"episodes": _mean_rows([demo_metrics(d, args.task, ta0) for d in demos.values()]),
                           "successes": int(sum(d["success"] for d in demos.values())),
                           "handover": _mean_nested([handover_table(d, ta0) for d in demos.values()])}
    if args.plot:
        plot_tracking(args.plot, demos[args.seeds[0]], first, ta0)
        out["plot"] = str(args.plot)
    print(json.dumps(_r(out)))
    return 0


if __name__ == "__main__":
    from admitdiff.errors import UserError

    try:
        raise SystemExit(main())
    except UserError as e:   # a user's mistake: one line, status 2 (as the admitdiff command)
        print(f"force_tracking: {e}", file=sys.stderr)
        raise SystemExit(2) from None
