"""Benchmark the LEAP vector retargeter at batch 1: latency per frame and accuracy. Prints one JSON object.

A smooth random joint trajectory (cosine blends between random key poses, 0.2 rad inside the limits) is
turned into human landmarks by the hand's own kinematics scaled by 1/alpha (v = f(q_true) / alpha),
optionally with tracking noise, and streamed through ``VectorRetargeter.retarget`` one frame at a time
(warm-started, the default config). Reported:

    latency_ms_p50 / p90     wall time per warm frame (the first, cold frame is reported apart)
    vector_error_mm_mean     mean || f_i(q) - alpha v_i || over the configured vectors
    fingertip_error_mm_mean  mean distance of the 4 retargeted fingertips from the true ones (palm frame)

    python tools/bench_retarget.py [--frames 300] [--noise-mm 0] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--frames-per-key", type=int, default=30, help="frames between random key poses (30 = 1 s at 30 Hz)")
    ap.add_argument("--noise-mm", type=float, default=0.0, help="Gaussian landmark noise, mm")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)

    from admitdiff.teleop.retarget import LeapHandKinematics, VectorRetargeter

    rt = VectorRetargeter()
    tip_kin = LeapHandKinematics(points=("if", "mf", "rf", "th"))
    g = torch.Generator().manual_seed(args.seed)
    n_keys = math.ceil(args.frames / args.frames_per_key) + 1
    keyq = rt.kin.random_q(n_keys, g, margin=0.2)
    seq = []
    for k in range(n_keys - 1):
        for f in range(args.frames_per_key):
            w = 0.5 - 0.5 * math.cos(math.pi * f / args.frames_per_key)
            seq.append(keyq[k] * (1 - w) + keyq[k + 1] * w)
    q_true = torch.stack(seq[:args.frames])                                   # (T, 16)
    lm = rt.kin.landmarks(q_true) / rt.config.alpha                            # (T, 21, 3)
    lm = lm + args.noise_mm * 1e-3 * torch.randn(lm.shape, generator=g, dtype=lm.dtype)

    rt.reset()
    times, verr, iters, q_out = [], [], [], []
    for t in range(lm.shape[0]):
        t0 = time.perf_counter()
        res = rt.retarget(lm[t])
        times.append(time.perf_counter() - t0)
        verr.append(float(res.vector_error[0]))
        iters.append(res.iterations)
        q_out.append(res.q)
    q_out = torch.stack(q_out)
    tip_err = torch.linalg.vector_norm(tip_kin.points(q_out) - tip_kin.points(q_true), dim=-1)  # (T, 4) m
    warm = np.asarray(times[1:]) * 1e3
    print(json.dumps({
        "frames": int(lm.shape[0]), "batch": 1, "torch_threads": torch.get_num_threads(),
        "noise_mm": args.noise_mm, "alpha": rt.config.alpha, "beta": rt.config.beta,
        "latency_ms_p50": round(float(np.percentile(warm, 50)), 3),
        "latency_ms_p90": round(float(np.percentile(warm, 90)), 3),
        "latency_ms_cold_first_frame": round(times[0] * 1e3, 3),
        "iterations_mean": round(float(np.mean(iters[1:])), 2),
        "vector_error_mm_mean": round(float(np.mean(verr)) * 1e3, 3),
        "fingertip_error_mm_mean": round(float(tip_err.mean()) * 1e3, 3),
        "cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
    }))


if __name__ == "__main__":
    main()
