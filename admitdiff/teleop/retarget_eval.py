"""Retargeting test cases and accuracy metrics, shared by ``tools/bench_retarget*.py`` and the tests.

A :class:`Case` is a landmark stream plus what the answer should be:

* ``human_case``: the human hand model (:mod:`admitdiff.teleop.human_hand`, adult link lengths, MediaPipe
  layout, human couplings) moving smoothly through the key poses the tasks use, seen by a moving camera
  with 1-2 mm landmark noise. The scale alpha is CALIBRATED from the first ``calib_s`` seconds (an open hand,
  :mod:`admitdiff.teleop.calibrate`, which needs 2 s of frames it accepts), as ``admitdiff teleop`` does;
  those frames are not scored. The target
  is alpha times the noise-free human points (hand frame); the LEAP cannot copy a human hand exactly, so
  the error floor is not zero.
* ``robot_case``: the LEAP hand's own keypoints at random smooth joint trajectories through 1/alpha (the
  easy case: the answer q_true is exact), in the hand frame, optionally noisy.

Metrics (:func:`evaluate`), all in mm (robot size), palm frame:

    fingertip_error_mm   mean distance of the 4 robot fingertips from the target tips after the best rigid
                         alignment (Kabsch: rotation + translation, no scale) of {wrist, 4 tips}; it removes
                         the hand-frame error that landmark noise causes (2 mm noise -> ~0.05 rad of frame)
    pinch_error_mm       | |th - f|_robot - alpha |th - f|_human | over thumb-finger pairs whose human gap
                         (noise-free) is under 40 mm
    joint_jerk           RMS third difference of q over time, rad/s^3 at the stream's rate (and the median
                         over frames of its per-frame RMS: one accepted restart dominates the RMS)
    objective            mean of the paper's cost sum_i ||f_i(q_t) - alpha v_i||^2 + beta ||q_t - q_{t-1}||^2, mm^2
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["Case", "human_case", "robot_case", "evaluate", "kabsch_residual", "percentiles_ms", "TIP_POINTS"]

TIP_POINTS = ("wrist", "th", "if", "mf", "rf")      # robot points scored, in this order
_HUMAN_POINTS = (0, 4, 8, 12, 16)                   # the matching human landmarks
PINCH_GAP_M = 0.040


@dataclass
class Case:
    """A landmark stream and its answer. Arrays over T frames."""

    name: str
    landmarks: np.ndarray            # (T, 21, 3) m, what the retargeter is fed
    alpha: float                     # scale to retarget with
    target_points: np.ndarray        # (T, 5, 3) m, TIP_POINTS targets (robot size; any rigid frame)
    human_gap: np.ndarray            # (T, 3) m, noise-free human thumb -> index/middle/ring distance
    fps: float
    q_true: np.ndarray | None = None # (T, 16) rad, where the answer is a LEAP pose
    info: dict | None = None


def human_case(kin, frames: int = 600, seed: int = 0, noise_mm: tuple[float, float] = (1.0, 2.0),
               calib_s: float = 3.0, hand=None, fps: float = 30.0) -> Case:
    """The human hand model through the task grasps (see the module docstring); ``kin`` a LeapHandKinematics."""
    from admitdiff.teleop.calibrate import ScaleCalibrator, robot_open_reach
    from admitdiff.teleop.human_hand import HumanHand, human_sequence
    hand = hand or HumanHand()
    seq = human_sequence(frames, fps=fps, seed=seed, hand=hand, noise_mm=noise_mm, open_s=calib_s)
    n0 = int(round(calib_s * fps))
    cal = ScaleCalibrator(robot_open_reach(kin))
    for lm in seq.landmarks[:n0]:
        cal.add(lm, 1.0 / fps)
    if cal.alpha is None:
        raise RuntimeError(f"scale calibration failed on the generated open hand: {cal.reason}")
    truth = seq.truth[n0:]
    pts = cal.alpha * truth[:, list(_HUMAN_POINTS)]
    gap = np.linalg.norm(truth[:, [8, 12, 16]] - truth[:, 4:5], axis=-1)
    return Case("human", seq.landmarks[n0:], float(cal.alpha), pts, gap, fps,
                info={"poses": list(seq.poses), "calibrated_alpha": float(cal.alpha), "calib_frames": cal.used,
                      "true_alpha": float(robot_open_reach(kin).mean() / hand.reach()[:3].mean())})


def robot_case(kin, frames: int = 300, seed: int = 0, noise_mm: float = 0.0, alpha: float = 1.24,
               frames_per_key: int = 30, fps: float = 30.0) -> Case:
    """LEAP keypoints along cosine blends between random key poses (0.2 rad inside the limits) / alpha."""
    g = torch.Generator().manual_seed(seed)
    n_keys = math.ceil(frames / frames_per_key) + 1
    keyq = kin.random_q(n_keys, g, margin=0.2)
    seq = []
    for k in range(n_keys - 1):
        for f in range(frames_per_key):
            w = 0.5 - 0.5 * math.cos(math.pi * f / frames_per_key)
            seq.append(keyq[k] * (1 - w) + keyq[k + 1] * w)
    q_true = torch.stack(seq[:frames])
    lm = kin.landmarks(q_true) / alpha
    lm = (lm + noise_mm * 1e-3 * torch.randn(lm.shape, generator=g, dtype=lm.dtype)).numpy()
    pts = _robot_points(kin, q_true.numpy())
    gap = np.linalg.norm(pts[:, 2:5] - pts[:, 1:2], axis=-1) / alpha
    return Case("robot", lm, alpha, pts, gap, fps, q_true=q_true.numpy())


def _robot_points(kin, q: np.ndarray) -> np.ndarray:
    from admitdiff.teleop.retarget import LeapHandKinematics
    k = LeapHandKinematics.__new__(LeapHandKinematics)
    k.__dict__.update(kin.__dict__)
    k.set_points(TIP_POINTS)
    return k.points(q).numpy()


def kabsch_residual(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Per-point distances after the best rigid map of P onto Q: P, Q (T, K, 3) -> (T, K)."""
    Pc, Qc = P - P.mean(1, keepdims=True), Q - Q.mean(1, keepdims=True)
    U, _, Vt = np.linalg.svd(Pc.transpose(0, 2, 1) @ Qc)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.zeros((len(P), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = U @ D @ Vt                                                  # Pc R ~ Qc (row vectors)
    return np.linalg.norm(Pc @ R - Qc, axis=-1)


def evaluate(q: np.ndarray, case: Case, kin, beta: float | None = None, targets: np.ndarray | None = None,
             robot_vectors=None) -> dict[str, float]:
    """Accuracy of a retargeted stream q (T, 16) on ``case`` (see the module docstring); ``targets`` (T, N, 3)
    (alpha v) with ``robot_vectors`` (q -> (T, N, 3)) and ``beta`` add the vector error and the objective."""
    q = np.asarray(q, dtype=float)
    pts = _robot_points(kin, q)                                     # (T, 5, 3)
    tip = kabsch_residual(pts, case.target_points)[:, 1:]           # (T, 4)
    gap_r = np.linalg.norm(pts[:, 2:5] - pts[:, 1:2], axis=-1)      # (T, 3) th -> if, mf, rf
    close = case.human_gap < PINCH_GAP_M
    pinch = np.abs(gap_r - case.alpha * case.human_gap)[close]
    jerk = np.diff(q, n=3, axis=0) * case.fps ** 3
    out = {"fingertip_error_mm": 1e3 * float(tip.mean()), "fingertip_error_mm_p90": 1e3 * float(np.percentile(tip, 90)),
           "pinch_error_mm": 1e3 * float(pinch.mean()) if pinch.size else float("nan"),
           "pinch_pairs": int(close.sum()), "joint_jerk_rad_s3": float(np.sqrt((jerk ** 2).mean())),
           "joint_jerk_rad_s3_median": float(np.median(np.sqrt((jerk ** 2).mean(-1))))}
    if case.q_true is not None:
        direct = np.linalg.norm(pts[:, 1:] - case.target_points[:, 1:], axis=-1)
        out["fingertip_error_mm_unaligned"] = 1e3 * float(direct.mean())
    if targets is not None and robot_vectors is not None:
        r = robot_vectors(q) - targets
        out["vector_error_mm"] = 1e3 * float(np.linalg.norm(r, axis=-1).mean())
        if beta is not None:
            dq = np.diff(q, axis=0)
            c = (r * r).sum((1, 2))
            c[1:] += beta * (dq * dq).sum(-1)
            out["objective_mm2"] = 1e6 * float(c.mean())
    return out


def percentiles_ms(seconds) -> dict[str, float]:
    """p50 / p90 / p99 of per-frame times (s) in ms."""
    t = 1e3 * np.asarray(seconds, dtype=float)
    return {f"p{p}": round(float(np.percentile(t, p)), 4) for p in (50, 90, 99)}
