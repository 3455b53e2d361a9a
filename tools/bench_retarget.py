"""Benchmark the LEAP vector retargeter at batch 1: latency per frame and accuracy. Prints one JSON object.

Two inputs (``admitdiff.teleop.retarget_eval``), each streamed through ``VectorRetargeter.retarget`` one frame
at a time (warm-started, the default config, one torch/numba thread):

    human   the human hand model (adult link lengths, MediaPipe's 21 landmarks, human joint couplings) moving
            smoothly through the task grasps (open, flat, power, fist, hook, pinch, tripod), seen by a moving
            camera with 1-2 mm landmark noise; alpha calibrated from 2 s of open hand first, as in teleop
    robot   the LEAP hand's own keypoints along random smooth joint trajectories, through 1/alpha (the easy
            case the earlier version of this benchmark measured), optionally noisy

Per row: latency_ms p50/p90/p99 of the warm frames (the first, cold frame apart) and the LM iterations run per
frame (restarts included: the tail without the machine's noise), fingertip error after a rigid alignment (mm),
pinch-distance error where the human thumb-finger gap is under 40 mm, joint jerk (rad/s^3), mean vector
error, the paper's objective, restarts tried/accepted; plus the load average while it ran and a noise floor:
p90/p50 of one frame retargeted over and over (constant work), timed the same way. The machine is shared:
compare rows of one run, or use tools/bench_retarget_dex.py, which interleaves.

    python tools/bench_retarget.py [--input human|robot|both] [--frames 600] [--seed 0] [--noise-mm 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch


def run_ours(case, config=None):
    """Stream ``case`` through a fresh VectorRetargeter; returns (q (T, 16), seconds per frame (T,), rt);
    ``rt.work`` gets the LM iterations run per frame (T,)."""
    from admitdiff.teleop.retarget import RetargetConfig, VectorRetargeter
    cfg = config or RetargetConfig()
    cfg.alpha = case.alpha
    rt = VectorRetargeter(cfg)
    rt.reset()
    qs, ts, work = [], [], []
    for lm in case.landmarks:
        t0 = time.perf_counter()
        res = rt.retarget(lm)
        ts.append(time.perf_counter() - t0)
        qs.append(res.q.numpy())
        work.append(res.work)
    rt.work = np.asarray(work)
    return np.stack(qs), np.asarray(ts), rt


def work_stats(work) -> dict:
    """p50 / p90 of the LM iterations run per frame (restarts included): the tail without machine noise."""
    p50, p90 = np.percentile(work, 50), np.percentile(work, 90)
    return {"lm_iterations_p50": float(p50), "lm_iterations_p90": float(p90),
            "lm_iterations_max": int(np.max(work)), "lm_iterations_p90_over_p50": round(float(p90 / p50), 3)}


def row(case, q, times, rt) -> dict:
    """One JSON row: latency, accuracy (retarget_eval.evaluate), restarts."""
    from admitdiff.teleop.retarget_eval import evaluate, percentiles_ms
    v, _ = rt.human_vectors(case.landmarks)
    acc = evaluate(q, case, rt.kin, beta=rt.config.beta, targets=case.alpha * v.numpy(),
                   robot_vectors=lambda x: rt.robot_vectors(x).numpy())
    lat = percentiles_ms(times[1:])
    out = {"input": case.name, "frames": len(q), "alpha": round(case.alpha, 4),
           **{f"latency_ms_{k}": v for k, v in lat.items()},
           "p90_over_p50": round(lat["p90"] / lat["p50"], 3),
           "latency_ms_cold_first_frame": round(1e3 * times[0], 3),
           **work_stats(rt.work[1:]),
           **{k: round(v, 4) if isinstance(v, float) else v for k, v in acc.items()},
           "restarts_tried": rt.escape_tries, "restarts_accepted": rt.escapes}
    if case.info:
        out.update({k: v for k, v in case.info.items() if k != "poses"})
    return out


def noise_floor(case, n: int = 600) -> float:
    """p90/p50 of retargeting the same frame ``n`` times (constant work: what the machine adds)."""
    from admitdiff.teleop.retarget import RetargetConfig, VectorRetargeter
    rt = VectorRetargeter(RetargetConfig(alpha=case.alpha))
    rt.reset()
    lm = case.landmarks[len(case.landmarks) // 2]
    rt.retarget(lm)
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        rt.retarget(lm)
        ts.append(time.perf_counter() - t0)
    return round(float(np.percentile(ts, 90) / np.percentile(ts, 50)), 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--input", choices=("human", "robot", "both"), default="both")
    ap.add_argument("--frames", type=int, default=600, help="scored frames per input (30 Hz)")
    ap.add_argument("--noise-mm", type=float, default=0.0, help="robot input: Gaussian landmark noise, mm")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")

    from admitdiff.teleop.retarget import LeapHandKinematics
    from admitdiff.teleop.retarget_eval import human_case, robot_case

    kin = LeapHandKinematics()
    cases = []
    if args.input in ("human", "both"):
        cases.append(human_case(kin, frames=args.frames, seed=args.seed))
    if args.input in ("robot", "both"):
        cases.append(robot_case(kin, frames=args.frames, seed=args.seed, noise_mm=args.noise_mm))
    load0 = os.getloadavg()
    rows = [row(c, *run_ours(c)) for c in cases]
    print(json.dumps({"rows": rows, "batch": 1, "torch_threads": torch.get_num_threads(),
                      "noise_floor_p90_over_p50": noise_floor(cases[0]),
                      "loadavg_1m_before_after": [round(load0[0], 2), round(os.getloadavg()[0], 2)],
                      "cpu_count": os.cpu_count(), "cpu": platform.processor() or platform.machine(),
                      "torch": torch.__version__}, indent=1))


if __name__ == "__main__":
    main()
