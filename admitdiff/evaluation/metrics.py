"""Per-episode metrics of the paper's evaluation (Sec. V-B), as small pure functions over numpy traces.

Traces are the 500 Hz per-physics-step records of the execution layer (world frame, SI, the force sign
of ``admitdiff.keys``): measured force F (T, 3) N, desired force F_d (T, 3) N, commanded and actual
positions (T, 3) m, at dt = 0.002 s.

- contact force statistics use the force magnitude |F| only while in contact (|F| above a threshold),
  so free-space motion does not dilute the mean (the paper's box plots are of contact force);
- force-tracking RMSE compares F_d with F (admittance mode) over the contact samples, per axis and as a
  vector norm; the paper reports ~0.8 N on Dragging;
- steady-pull tracking RMSE (issue 23, the paper's figure) is the same RMSE over the *steady* samples only:
  in contact and, where the task has a progress coordinate (drawer opening, door hinge angle, insertion
  depth), in the 10 Hz steps in which that coordinate increased (the object is being moved), leaving out
  the first ``STEADY_TRANSIENT_S`` of each such run (the force building up as the pull starts);
- chatter is the power (N^2) of the measured force above ``CHATTER_CUTOFF_HZ`` during contact: Welch's
  PSD (Hann window, linear detrend) of each axis on every contact run at least one window long, integrated
  above the cut-off, summed over the axes, and averaged over the runs weighted by their length. A sinusoid
  of amplitude A above the cut-off contributes A^2 / 2;
- force-limit hits are the substeps in which the executor's force limit acted (``keys.TRACE_LIMITS``);
- hand-over steps compare the change of a 10 Hz command (p_d or F_d) between the last point of chunk i and
  the first of chunk i + 1 with the change between consecutive points inside a chunk;
- smoothness is the RMS jerk of the actual end-effector path (m/s^3), by third finite differences;
  lower is smoother;
- success rates carry Wilson 95 % score intervals, because 20 trials is a small sample.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from admitdiff import keys

CONTACT_THRESHOLD_N = 1.0  # N, |F| above this counts as contact
STEADY_TRANSIENT_S = 0.5   # s at the start of each pull (moving run) left out: the force building up
CHATTER_CUTOFF_HZ = 5.0    # Hz; the demonstrations' pull force varies well below it, chunk hand-overs at 10 Hz
CHATTER_WINDOW_S = 0.5     # s, Welch segment: 2 Hz bins, and short contact runs still count
CONTACT_GAP_S = 0.1        # s, contact runs separated by less than this are one run (|F| dipping under 1 N)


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
    """RMSE of F_d − F (N): per axis (x, y, z) and of the vector error norm, over ``mask`` (default all); and the
    per-axis mean of F_d − F (``bias_*_n``, N: a standing offset, e.g. the hand held a millimetre off p_d against
    a stiff axis, rather than a fluctuation; rmse^2 = bias^2 + variance per axis)."""
    f, fd = _as_traj(force, "force"), _as_traj(force_desired, "force_desired")
    if f.shape != fd.shape:
        raise ValueError(f"force {f.shape} and force_desired {fd.shape} differ in shape")
    m = np.ones(len(f), bool) if mask is None else np.asarray(mask, bool)
    if m.shape != (len(f),):
        raise ValueError(f"mask must have shape ({len(f)},), got {m.shape}")
    if not m.any():
        return {f"{k}_{a}_n": math.nan for k in ("rmse", "bias") for a in "xyz"} | {"rmse_n": math.nan}
    e = (fd - f)[m]                                   # (N, 3)
    per, bias = np.sqrt((e ** 2).mean(axis=0)), e.mean(axis=0)
    return {**{f"rmse_{a}_n": float(per[i]) for i, a in enumerate("xyz")},
            **{f"bias_{a}_n": float(bias[i]) for i, a in enumerate("xyz")},
            "rmse_n": float(np.sqrt((e ** 2).sum(axis=1).mean()))}


def steady_mask(force, dt: float, moving=None, transient_s: float = STEADY_TRANSIENT_S,
                threshold_n: float = CONTACT_THRESHOLD_N, max_gap_s: float = CONTACT_GAP_S) -> np.ndarray:
    """(T,) bool: the steady-pull samples of a 500 Hz episode: in contact and ``moving`` (a (T,) bool, e.g.
    the task's progress increasing; None: in contact), at least ``transient_s`` after the start of the moving
    (or contact) run they belong to, so the force build-up of each pull is left out. Runs separated by at
    most ``max_gap_s`` are one run (a stutter of the object does not restart the transient)."""
    c = contact_mask(force, threshold_n)
    base = c.copy()
    if moving is not None:
        mv = np.asarray(moving, bool)
        if mv.shape != c.shape:
            raise ValueError(f"moving must have shape {c.shape}, got {mv.shape}")
        base &= mv
    out = np.zeros_like(c)
    skip = int(round(transient_s / dt))
    for a, b in runs(base, max_gap=int(round(max_gap_s / dt))):
        out[a + skip:b] = True
    return out & base


def runs(mask, min_len: int = 1, max_gap: int = 0) -> list[tuple[int, int]]:
    """Half-open [start, stop) index ranges of the True runs of a (T,) bool mask, gaps of at most ``max_gap``
    False samples closed, runs shorter than ``min_len`` dropped."""
    m = np.asarray(mask, bool)
    idx = np.flatnonzero(m)
    if not idx.size:
        return []
    breaks = np.flatnonzero(np.diff(idx) > max_gap + 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    stops = np.concatenate([idx[breaks], [idx[-1]]]) + 1
    return [(int(a), int(b)) for a, b in zip(starts, stops) if b - a >= min_len]


def band_powers(x, dt: float, edges_hz, window_s: float = CHATTER_WINDOW_S) -> np.ndarray | None:
    """(bands, C) power (unit^2) of each column of a (T, C) or (T,) signal in each band ``edges_hz[i] < f <=
    edges_hz[i+1]``: one Welch PSD (Hann, linear detrend, half overlap) integrated over the bins of each band.
    A sinusoid of amplitude A inside a band contributes A^2 / 2 to it. None if shorter than a window."""
    from scipy.signal import welch

    a = np.asarray(x, dtype=np.float64)
    a = a[:, None] if a.ndim == 1 else a
    n = int(round(window_s / dt))
    if len(a) < n:
        return None
    f, p = welch(a, fs=1.0 / dt, window="hann", nperseg=n, detrend="linear", axis=0, scaling="density")
    return np.stack([p[(f > lo) & (f <= hi)].sum(axis=0) for lo, hi in zip(edges_hz[:-1], edges_hz[1:])]) \
        * (f[1] - f[0])


def band_power(x, dt: float, low_hz: float, high_hz: float = math.inf,
               window_s: float = CHATTER_WINDOW_S) -> float:
    """Power (unit^2) of a (T, 3) or (T,) signal in the band ``low_hz`` < f <= ``high_hz``, summed over columns
    (:func:`band_powers`). NaN if shorter than a window."""
    bp = band_powers(x, dt, (low_hz, high_hz), window_s)
    return math.nan if bp is None else float(bp.sum())


def high_frequency_power(x, dt: float, cutoff_hz: float = CHATTER_CUTOFF_HZ,
                         window_s: float = CHATTER_WINDOW_S) -> float:
    """Power (unit^2) of a (T, 3) or (T,) signal above ``cutoff_hz`` (:func:`band_power` up to Nyquist)."""
    return band_power(x, dt, cutoff_hz, math.inf, window_s)


def run_band_powers(x, dt: float, mask, edges_hz, window_s: float = CHATTER_WINDOW_S,
                    max_gap_s: float = CONTACT_GAP_S) -> list[list[float]] | None:
    """Per-column power (unit^2) in each band ``edges_hz[i] < f <= edges_hz[i+1]`` of a (T, C) signal on the runs
    of ``mask`` (gaps of up to ``max_gap_s`` closed) at least a Welch window long, averaged weighted by run
    length: a (bands, C) nested list, or None if no run is long enough. The runs and the weighting of the chatter
    (:func:`chatter_axes`: the force's one band above ``CHATTER_CUTOFF_HZ``)."""
    a = np.asarray(x, dtype=np.float64)
    a = a[:, None] if a.ndim == 1 else a
    segs = runs(np.asarray(mask, bool), min_len=int(round(window_s / dt)), max_gap=int(round(max_gap_s / dt)))
    if not segs:
        return None
    per_run = np.stack([band_powers(a[s:b], dt, edges_hz, window_s) for s, b in segs])   # (runs, bands, C)
    return np.average(per_run, axis=0, weights=[b - s for s, b in segs]).tolist()


def chatter_axes(force, dt: float, mask=None, cutoff_hz: float = CHATTER_CUTOFF_HZ,
                 window_s: float = CHATTER_WINDOW_S, max_gap_s: float = CONTACT_GAP_S,
                 threshold_n: float = CONTACT_THRESHOLD_N) -> tuple[float, float, float]:
    """Chatter per world axis (N^2, x, y, z): the measured force's power above ``cutoff_hz`` on the runs of
    ``mask`` (default: the contact samples) at least a Welch window long, averaged weighted by run length
    (:func:`run_band_powers`). NaN on every axis if no such run."""
    f = _as_traj(force, "force")
    m = contact_mask(f, threshold_n) if mask is None else np.asarray(mask, bool)
    bp = run_band_powers(f, dt, m, (cutoff_hz, math.inf), window_s, max_gap_s)
    return (math.nan,) * 3 if bp is None else tuple(float(v) for v in bp[0])  # type: ignore[return-value]


def chatter_power(force, dt: float, mask=None, **kw) -> float:
    """Chatter (N^2): the sum over the axes of :func:`chatter_axes` (the power of a (T, 3) signal is the sum of
    its columns'); NaN if no contact run is a window long."""
    return float(sum(chatter_axes(force, dt, mask, **kw)))


def limit_hits(trace_limits, names) -> dict[str, int]:
    """Substeps each safety limit acted over an episode: ``trace_limits`` (..., len(names)) int counts."""
    a = np.asarray(trace_limits).reshape(-1, len(names))
    return {n: int(a[:, i].sum()) for i, n in enumerate(names)}


def handover_steps(points, chunk_len: int, mask=None) -> dict:
    """Steps of a 10 Hz command sequence at chunk hand-overs vs inside chunks.

    ``points`` (T, D): the executed points in order (chunk i = rows i*chunk_len .. (i+1)*chunk_len - 1);
    step j = points[j] - points[j-1] for j >= 1 is a hand-over when j % chunk_len == 0. ``mask`` (T,) bool
    keeps the steps j with mask[j] (e.g. the steps executed in contact). Returns the mean vector-norm step at
    hand-overs and inside chunks (the unit of ``points``), their ratio, the mean absolute step per column of
    each, and the counts. NaN where a set is empty."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"points must have shape (T, D), got {p.shape}")
    if int(chunk_len) != chunk_len or chunk_len < 1:
        raise ValueError(f"chunk_len must be an int >= 1, got {chunk_len!r}")
    d = np.diff(p, axis=0)                                        # step j is d[j - 1]
    j = np.arange(1, len(p))
    keep = np.ones(len(d), bool) if mask is None else np.asarray(mask, bool)[1:]
    at = keep & (j % chunk_len == 0)
    inside = keep & (j % chunk_len != 0)

    def mean_norm(sel):
        return float(np.linalg.norm(d[sel], axis=1).mean()) if sel.any() else math.nan

    def axis_mean(sel):
        return [float(v) for v in np.abs(d[sel]).mean(axis=0)] if sel.any() else [math.nan] * p.shape[1]

    h, w = mean_norm(at), mean_norm(inside)
    return {"handover": h, "inside": w, "ratio": h / w if w > 0 else math.nan,
            "handover_axis": axis_mean(at), "inside_axis": axis_mean(inside),
            "n_handover": int(at.sum()), "n_inside": int(inside.sum())}


def command_jitter(points, mask=None) -> list[float]:
    """RMS per column of the second difference p[j+1] - 2 p[j] + p[j-1] of a 10 Hz command sequence ``points``
    (T, D), over the interior steps j with ``mask[j]`` (T,) bool (None: all); the unit of ``points``, NaN per
    column where none is kept. Zero for a command moving at constant velocity: it measures the wobble about a
    smooth path (a sampler's point-to-point spread), not the motion, which the step sizes of
    :func:`handover_steps` also count."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"points must have shape (T, D), got {p.shape}")
    if len(p) < 3:
        return [math.nan] * p.shape[1]
    d2 = np.diff(p, n=2, axis=0)                                 # (T - 2, D), centred at j = 1 .. T - 2
    keep = np.ones(len(d2), bool) if mask is None else np.asarray(mask, bool)[1:-1]
    if not keep.any():
        return [math.nan] * p.shape[1]
    return [float(v) for v in np.sqrt((d2[keep] ** 2).mean(axis=0))]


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
    tracking_rmse_n: float        # all contact samples; NaN in position mode (no force is tracked)
    jerk_rms: float               # m/s^3
    latency_ms_p50: float         # policy inference latency
    steady_rmse_n: float = math.nan       # steady-pull samples only (steady_mask); NaN in position mode
    steady_fraction: float = math.nan     # share of the episode's samples that are steady pull
    chatter_n2: float = math.nan          # measured force power above CHATTER_CUTOFF_HZ in contact, N^2
    force_limit_hits: float = math.nan    # substeps with the force limit acting
    handover_pd_m: float = math.nan       # mean |p_d step| at chunk hand-overs in contact, m
    inside_pd_m: float = math.nan         # mean |p_d step| between points inside a chunk in contact, m
    handover_fd_n: float = math.nan       # mean |F_d step| at chunk hand-overs in contact, N
    inside_fd_n: float = math.nan         # mean |F_d step| inside a chunk in contact, N
    handover_finger_rad: float = math.nan  # mean |finger-target step| (16-joint norm) at hand-overs in contact, rad
    inside_finger_rad: float = math.nan    # the same inside a chunk in contact, rad
    pd_jitter_x_m: float = math.nan       # RMS second difference of the executed p_d per world axis in contact, m
    pd_jitter_y_m: float = math.nan       # (command_jitter: 0 for a constant-velocity command)
    pd_jitter_z_m: float = math.nan
    chatter_x_n2: float = math.nan        # chatter per world axis (chatter_axes), N^2; they sum to chatter_n2
    chatter_y_n2: float = math.nan
    chatter_z_n2: float = math.nan
    steady_rmse_x_n: float = math.nan     # steady-pull RMSE of F_d − F per world axis, N (admittance mode)
    steady_rmse_y_n: float = math.nan
    steady_rmse_z_n: float = math.nan
    steady_bias_x_n: float = math.nan     # steady-pull mean of F_d − F per world axis, N (a standing offset)
    steady_bias_y_n: float = math.nan
    steady_bias_z_n: float = math.nan

    def to_dict(self) -> dict:
        return asdict(self)


def episode_metrics(*, success: bool, duration_s: float, force, force_desired, pos, dt: float,
                    latencies_s=(), mode: str = "admittance", threshold_n: float = CONTACT_THRESHOLD_N,
                    moving=None, force_limited=None, points=None, chunk_len: int | None = None) -> EpisodeMetrics:
    """The metrics row of one episode from its 500 Hz traces (T, 3). Optional: ``moving`` (T,) bool for the
    steady pull (None: every post-transient contact sample), ``force_limited`` (steps,) substep counts of the
    force limit, and the executed 10 Hz ``points`` (steps, 28) with ``chunk_len`` for the hand-over steps
    (a step counts as in contact when any of its substeps is)."""
    stats = contact_force_stats(force, threshold_n)
    rmse, steady = math.nan, {}
    contact = contact_mask(force, threshold_n)
    smask = steady_mask(force, dt, moving, threshold_n=threshold_n)
    if mode == "admittance":
        rmse = tracking_rmse(force, force_desired, contact)["rmse_n"]
        steady = tracking_rmse(force, force_desired, smask)
    lat = np.asarray(latencies_s, dtype=np.float64)
    axes = chatter_axes(force, dt, contact)    # one Welch pass per contact run for the total and the axes
    extra = {f"steady_{k}": v for k, v in steady.items()}
    extra.update({"steady_fraction": float(smask.mean()) if len(smask) else math.nan,
             "chatter_n2": float(sum(axes)),   # chatter_power without a second pass
             **dict(zip(("chatter_x_n2", "chatter_y_n2", "chatter_z_n2"), axes)),
             "force_limit_hits": float(np.sum(force_limited)) if force_limited is not None else math.nan})
    if points is not None and chunk_len:
        pts = np.asarray(points, dtype=np.float64)
        step_contact = contact[: len(pts) * (len(contact) // max(len(pts), 1))].reshape(len(pts), -1).any(axis=1)
        hp = handover_steps(pts[:, keys.ACTION_POS], chunk_len, step_contact)
        hf = handover_steps(pts[:, keys.ACTION_FORCE], chunk_len, step_contact)
        hg = handover_steps(pts[:, keys.ACTION_FINGERS], chunk_len, step_contact)
        extra.update(handover_pd_m=hp["handover"], inside_pd_m=hp["inside"], handover_fd_n=hf["handover"],
                     inside_fd_n=hf["inside"], handover_finger_rad=hg["handover"], inside_finger_rad=hg["inside"])
        extra.update(zip(("pd_jitter_x_m", "pd_jitter_y_m", "pd_jitter_z_m"),
                         command_jitter(pts[:, keys.ACTION_POS], step_contact)))
    return EpisodeMetrics(success=bool(success), duration_s=float(duration_s), tracking_rmse_n=rmse,
                          jerk_rms=rms_jerk(pos, dt),
                          latency_ms_p50=float(np.median(lat) * 1e3) if lat.size else math.nan, **stats, **extra)
