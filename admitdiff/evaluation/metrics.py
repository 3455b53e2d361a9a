"""Per-episode metrics of the paper's evaluation (Sec. V-B), as small pure functions over numpy traces.

Traces are the 500 Hz per-physics-step records of the execution layer (world frame, SI, the force sign
of ``admitdiff.keys``): measured force F (T, 3) N, desired force F_d (T, 3) N, commanded and actual
positions (T, 3) m, at dt = 0.002 s.

- contact force statistics use the force magnitude |F| only while in contact (|F| above a threshold),
  so free-space motion does not dilute the mean (the paper's box plots are of contact force);
- force-tracking RMSE compares F_d with F (admittance mode) over the contact samples, per axis and as a
  vector norm; the paper reports ~0.8 N on Dragging;
- smoothness is the RMS jerk of the actual end-effector path (m/s^3), by third finite differences;
  lower is smoother;
- success rates carry Wilson 95 % score intervals, because 20 trials is a small sample.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

CONTACT_THRESHOLD_N = 1.0  # N, |F| above this counts as contact


def _as_traj(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (T, 3), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN/inf")
    return a


def contact_mask(force, threshold_n: float = CONTACT_THRESHOLD_N) -> np.ndarray:
    """(T,) bool: samples whose force magnitude exceeds ``threshold_n``."""
    return np.linalg.norm(_as_traj(force, "force"), axis=1) > threshold_n


def contact_force_stats(force, threshold_n: float = CONTACT_THRESHOLD_N) -> dict[str, float]:
    """Mean, std and peak of |F| (N) over contact samples; NaN mean/std when there is no contact."""
    f = np.linalg.norm(_as_traj(force, "force"), axis=1)
    c = f > threshold_n
    if not c.any():
        return {"contact_fraction": 0.0, "force_mean_n": math.nan, "force_std_n": math.nan,
                "force_peak_n": float(f.max(initial=0.0))}
    return {"contact_fraction": float(c.mean()), "force_mean_n": float(f[c].mean()),
            "force_std_n": float(f[c].std()), "force_peak_n": float(f.max())}


def tracking_rmse(force, force_desired, mask=None) -> dict[str, float]:
    """RMSE of F_d − F (N): per axis (x, y, z) and of the vector error norm, over ``mask`` (default all)."""
    f, fd = _as_traj(force, "force"), _as_traj(force_desired, "force_desired")
    if f.shape != fd.shape:
        raise ValueError(f"force {f.shape} and force_desired {fd.shape} differ in shape")
    m = np.ones(len(f), bool) if mask is None else np.asarray(mask, bool)
    if m.shape != (len(f),):
        raise ValueError(f"mask must have shape ({len(f)},), got {m.shape}")
    if not m.any():
        return {"rmse_x_n": math.nan, "rmse_y_n": math.nan, "rmse_z_n": math.nan, "rmse_n": math.nan}
    e = (fd - f)[m]
    per = np.sqrt((e ** 2).mean(axis=0))
    return {"rmse_x_n": float(per[0]), "rmse_y_n": float(per[1]), "rmse_z_n": float(per[2]),
            "rmse_n": float(np.sqrt((e ** 2).sum(axis=1).mean()))}


def rms_jerk(pos, dt: float) -> float:
    """RMS of the third time derivative of a (T, 3) path sampled every ``dt`` s (m/s^3)."""
    p = _as_traj(pos, "pos")
    if dt <= 0:
        raise ValueError(f"dt must be > 0 s, got {dt}")
    if len(p) < 4:
        return math.nan
    j = np.diff(p, n=3, axis=0) / dt ** 3
    return float(np.sqrt((j ** 2).sum(axis=1).mean()))


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95 % by default)."""
    if trials < 0 or not (0 <= successes <= trials):
        raise ValueError(f"need 0 <= successes <= trials, got {successes}/{trials}")
    if trials == 0:
        return (0.0, 1.0)
    p = successes / trials
    den = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / den
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass
class EpisodeMetrics:
    success: bool
    duration_s: float
    contact_fraction: float
    force_mean_n: float
    force_std_n: float
    force_peak_n: float
    tracking_rmse_n: float        # NaN in position mode (no force is tracked)
    jerk_rms: float               # m/s^3
    latency_ms_p50: float         # policy inference latency

    def to_dict(self) -> dict:
        return asdict(self)


def episode_metrics(*, success: bool, duration_s: float, force, force_desired, pos, dt: float,
                    latencies_s=(), mode: str = "admittance",
                    threshold_n: float = CONTACT_THRESHOLD_N) -> EpisodeMetrics:
    stats = contact_force_stats(force, threshold_n)
    rmse = math.nan
    if mode == "admittance":
        rmse = tracking_rmse(force, force_desired, contact_mask(force, threshold_n))["rmse_n"]
    lat = np.asarray(latencies_s, dtype=np.float64)
    return EpisodeMetrics(success=bool(success), duration_s=float(duration_s), tracking_rmse_n=rmse,
                          jerk_rms=rms_jerk(pos, dt),
                          latency_ms_p50=float(np.median(lat) * 1e3) if lat.size else math.nan, **stats)
