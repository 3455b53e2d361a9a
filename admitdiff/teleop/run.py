"""``admitdiff teleop``: drive the simulated robot from a teleoperation device and record demonstrations.

The loop runs at the policy rate (10 Hz). Each update: the device is read, the wrist pose is mapped and the
hand retargeted (``TeleopSession``), and the resulting pose + finger targets are executed for 0.1 s by the
SAME execution path as policies and scripted demonstrators (``demos.base.demo_env``: ChunkExecution over
the task env, one point per step, admittance mode: 500 Hz admittance against the live F/T). The operator asks for no force (F_d = 0): the arm is compliant to
contact with the task's gains, and the operator regulates force through the vibration feedback, as in the
paper's system. Headless, the feedback is a terminal force gauge; with ``--haptics PORT`` it also goes to
the vibration-motor controller.

Hand landmarks (Leap Motion, or a replay that has them) are retargeted at a scale measured from the operator:
for the first 2 s of tracked open hand the fingers hold while ``TeleopSession`` calibrates alpha (message on
the terminal; ``hand_scale`` in the summary), see :mod:`admitdiff.teleop.calibrate`.

With ``--record DIR`` the episode is written to the same demonstration store as ``admitdiff collect``
(observations, the reached-pose/finger/filtered-force label, the commanded point), so teleoperated and
scripted demonstrations train alike. The simulator is imported only here, not by ``admitdiff.teleop``.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from admitdiff import keys

GAUGE_MAX_N = 20.0


def force_gauge(force_n: float, width: int = 30, max_n: float = GAUGE_MAX_N) -> str:
    """A terminal bar for the contact-force magnitude, e.g. ``|#######-----|  7.1 N``."""
    f = float(np.clip(force_n / max_n, 0.0, 1.0))
    n = int(round(f * width))
    return f"|{'#' * n}{'-' * (width - n)}| {force_n:5.1f} N"


def _report_calibration(info: dict, out, seen: set) -> None:
    """Tell the operator when to hold the hand open, and what scale came out (once per calibration)."""
    if info.get("calibrating") and "start" not in seen:
        seen.add("start")
        print("\nhand scale: hold your hand open, fingers straight and together, for 2 s", file=out, flush=True)
    elif "calibration" in info:
        seen.discard("start")
        print(f"\nhand scale: {info['calibration']}", file=out, flush=True)


def _teleop_steps(env, td, session, sim, limit: float, out, haptics, haptics_port, gauge: bool):
    """Step ``env`` with the operator's commands until they quit, the task is done or ``limit`` s pass; the
    force gauge and a lost haptics port reported on ``out``. Returns (the per-step rows, the step count)."""
    import torch

    from admitdiff.demos.base import observation, step_label

    r = sim.robot
    rows: dict[str, list] = {}
    obs = observation(td)
    steps, warned, seen = 0, False, set()
    try:
        while steps * keys.POLICY_DT < limit:
            cmd = session.step(r.ee_pos().copy(), r.ee_quat().copy(), r.wrench()[:3], keys.POLICY_DT)
            if cmd.quit:
                break
            _report_calibration(cmd.info, out, seen)
            point = cmd.action(force_d=np.zeros(3))
            td = env.step(td.set("action", torch.from_numpy(point)[None]))["next"]
            steps += 1
            after = observation(td)
            row = dict(obs)
            row[keys.ACTION] = step_label(after, point)
            row["pos_cmd"] = point
            for k, v in row.items():
                rows.setdefault(k, []).append(v)
            obs = after
            if bool(td.get("done")):
                break
            if haptics is not None and haptics.degraded and not warned:
                print(f"\nwarning: haptics port {haptics_port} lost ({haptics.last_error}); continuing without "
                      "vibration feedback", file=out)
                warned = True
            if gauge:
                print("\r" + force_gauge(float(np.linalg.norm(r.wrench()[:3]))) +
                      ("  [engaged]" if cmd.engaged else "  [clutch out]"), end="", file=out, flush=True)
    finally:
        if gauge:
            print(file=out)
    return rows, steps


def run_teleop(task: str, device: str, *, record: str | None = None, seed: int = 0, max_seconds: float | None = None,
               haptics_port: str | None = None, images: bool = False, gauge: bool = True, stream=None) -> dict:
    """Run one teleoperated episode; returns a summary (and the episode index when recorded)."""
    import torch

    from admitdiff.demos.base import demo_env
    from admitdiff.sim.tasks.base import TaskSim
    from admitdiff.teleop.devices import open_device
    from admitdiff.teleop.haptics import HapticsConfig, HapticsSender
    from admitdiff.teleop.session import TeleopConfig, TeleopSession

    if task not in keys.TASKS:
        raise ValueError(f"unknown task {task!r}; choices are {list(keys.TASKS)}")
    if device.startswith("replay:"):
        dev = open_device("replay", path=device.split(":", 1)[1])
    else:
        dev = open_device(device)
    haptics = HapticsSender(HapticsConfig(), port=haptics_port) if haptics_port else None
    sim = TaskSim(task, render=images, cameras=None if images else ())
    env = demo_env(sim, "admittance", max_seconds)   # the one execution path, one point per step
    env.base_env.seed_next_episode(seed)
    td = env.reset()
    params = env.base_env.params
    session = TeleopSession(dev, haptics=haptics, config=TeleopConfig(calibrate_scale=True))
    r = sim.robot
    session.start(r.ee_pos().copy(), r.ee_quat().copy(), r.fingers())
    limit = sim.time_limit if max_seconds is None else float(max_seconds)
    t0 = time.perf_counter()
    try:
        rows, steps = _teleop_steps(env, td, session, sim, limit, stream or sys.stderr, haptics, haptics_port, gauge)
    finally:
        session.close()
        if haptics is not None:
            haptics.close()
    success = sim.success()
    summary = {"task": task, "device": device, "seed": seed, "steps": steps, "success": bool(success),
               "wall_s": round(time.perf_counter() - t0, 2), "hand_scale": session.hand_scale}
    if record and steps:
        from admitdiff.data import EpisodeMeta, EpisodeStore

        store = EpisodeStore.open_or_create(record, task)
        ep = {k: torch.from_numpy(np.ascontiguousarray(np.stack(v))) for k, v in rows.items()}
        meta = EpisodeMeta(seed=seed, success=bool(success), task=task, rate_hz=1.0 / keys.POLICY_DT,
                           params={k: float(v) for k, v in params.items()},
                           info={"source": "teleop", "device": device, "force_d": "zero (compliant)"})
        summary["episode"] = store.append_episode(ep, meta)
        summary["store"] = str(record)
    env.close()
    sim.close()
    return summary
