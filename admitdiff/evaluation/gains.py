"""``admitdiff tune-gains``: fit the admittance gains of a task in sim, beyond the paper's hand tuning.

1. Record rollouts: the task's scripted compliant demonstrator runs ``episodes`` randomized episodes with
   the paper's gains (``conf/task/<task>.yaml``), recording the 500 Hz traces (measured and desired force,
   desired and actual position).
2. Identify a per-axis contact model (unilateral spring-damper) from the measured (position, force) pairs
   (``control.tuning.identify_contact``).
3. Tune M, B, K per axis by gradient descent through the differentiable controller closed on that model,
   minimizing force-tracking RMSE with the damping ratio kept >= 0.7 by construction
   (``control.tuning.tune_gains``).
4. Validate in sim: rerun the SAME episodes (same seeds) with the tuned gains and compare the measured
   force-tracking RMSE (F_d vs F over contact samples) of the paper's gains and the tuned ones.

The report (JSON) and the tuned ``admittance`` block (YAML, to paste into ``conf/task/<task>.yaml``) go to
``results/tune-gains/<task>/``. Nothing in ``conf/`` is changed by the command.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
import yaml

from admitdiff import keys
from admitdiff.evaluation.metrics import contact_mask, tracking_rmse
from admitdiff.evaluation.results import atomic_write_bytes, atomic_write_json

TUNE_SEED_BASE = 900_000  # worlds used for gain tuning (apart from training 0.. and evaluation 1e6..)


def _record(task: str, seeds: list[int], admittance: dict | None) -> list[dict[str, np.ndarray]]:
    from admitdiff.demos.base import make_sim, run_episode
    from admitdiff.sim.tasks.base import TaskConfig

    cfg = TaskConfig.load(task)
    if admittance is not None:
        cfg = TaskConfig.load(task, admittance=admittance)
    sim = make_sim(task, cfg=cfg)
    out = []
    for s in seeds:
        rec = run_episode(task, s, sim=sim)
        out.append({k: rec.steps[k].reshape(-1, 3) for k in
                    (keys.TRACE_POS, keys.TRACE_FORCE, keys.TRACE_POS_DESIRED, keys.TRACE_FORCE_DESIRED)}
                   | {"success": rec.success})
    sim.close()
    return out


def _identify_per_axis(identify_contact, pos: torch.Tensor, force: torch.Tensor):
    """A spring-damper contact per axis where one fits; axes whose force does not grow with penetration
    (e.g. the drawer's sliding friction along x) are left free (k_e = 0) and reported."""
    from admitdiff.control.tuning import ContactModel

    fields = {"stiffness": [0.0] * 3, "surface": [0.0] * 3, "damping": [0.0] * 3, "normal_sign": [1.0] * 3,
              "r2": [float("nan")] * 3, "n_contact": [0] * 3}
    free = {}
    for a in range(3):
        only = torch.zeros_like(force)
        only[..., a] = force[..., a]
        try:
            m = identify_contact(pos, only)
        except ValueError as e:
            free["xyz"[a]] = str(e)
            continue
        for k in fields:
            fields[k][a] = getattr(m, k)[a]
    return ContactModel(**{k: tuple(v) for k, v in fields.items()}), free


def _sim_rmse(rollouts: list[dict]) -> dict[str, float]:
    vals, per_ep = [], []
    for r in rollouts:
        m = contact_mask(r[keys.TRACE_FORCE])
        e = tracking_rmse(r[keys.TRACE_FORCE], r[keys.TRACE_FORCE_DESIRED], m)["rmse_n"]
        per_ep.append(e)
        if m.any():
            vals.append(((r[keys.TRACE_FORCE_DESIRED] - r[keys.TRACE_FORCE])[m] ** 2).sum(1))
    allv = np.concatenate(vals) if vals else np.array([np.nan])
    return {"rmse_n": float(np.sqrt(allv.mean())), "per_episode_rmse_n": per_ep,
            "successes": int(sum(r["success"] for r in rollouts))}


def tune_task_gains(task: str, episodes: int = 3, steps: int = 150, lr: float = 0.05,
                    out_dir: str | Path = "results/tune-gains", seed: int = TUNE_SEED_BASE) -> dict:
    from admitdiff.control.admittance import AdmittanceConfig
    from admitdiff.control.tuning import ControlTraces, identify_contact, tune_gains
    from admitdiff.sim.tasks.base import TaskConfig

    if task not in keys.TASKS:
        raise ValueError(f"unknown task {task!r}; choices are {list(keys.TASKS)}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    t0 = time.perf_counter()
    seeds = [seed + i for i in range(episodes)]
    paper = TaskConfig.load(task).admittance_config()
    before = _record(task, seeds, None)
    T = min(len(r[keys.TRACE_POS]) for r in before)  # tune on a common length (B, T, 3)
    stack = lambda k: torch.as_tensor(np.stack([r[k][:T] for r in before]))  # noqa: E731
    contact, free_axes = _identify_per_axis(identify_contact, stack(keys.TRACE_POS), stack(keys.TRACE_FORCE))
    traces = ControlTraces(stack(keys.TRACE_POS_DESIRED), stack(keys.TRACE_FORCE_DESIRED),
                           p0=stack(keys.TRACE_POS)[:, 0])
    tuned, model_report = tune_gains(contact, traces, paper, steps=steps, lr=lr)
    tuned_block = dict(TaskConfig.load(task).admittance)
    for name in ("mass", "damping", "stiffness"):
        tuned_block[name] = [round(float(x), 4) for x in np.asarray(getattr(tuned, name), dtype=float).reshape(3)]
    AdmittanceConfig.from_dict(tuned_block)  # validates
    after = _record(task, seeds, tuned_block)
    report = {
        "task": task, "seeds": seeds,
        "paper_gains": {n: np.asarray(getattr(paper, n), float).reshape(-1).tolist() for n in ("mass", "damping", "stiffness")},
        "tuned_gains": {n: tuned_block[n] for n in ("mass", "damping", "stiffness")},
        "free_axes": free_axes,
        "contact_model": {"stiffness_n_per_m": list(contact.stiffness), "surface_m": list(contact.surface),
                          "damping": list(contact.damping), "normal_sign": list(contact.normal_sign),
                          "r2": list(contact.r2)},
        "model_rmse_n": {"paper": model_report["rmse_before"], "tuned": model_report["rmse_after"]},
        "zeta_contact": [float(z) for z in np.asarray(model_report["zeta_contact"]).reshape(-1)],
        "sim_rmse_n": {"paper": _sim_rmse(before), "tuned": _sim_rmse(after)},
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    out = Path(out_dir) / task
    atomic_write_json(out / "report.json", report)
    atomic_write_bytes(out / "tuned_admittance.yaml",
                       yaml.safe_dump({"admittance": tuned_block}, sort_keys=False).encode())
    report["out"] = str(out)
    return report
