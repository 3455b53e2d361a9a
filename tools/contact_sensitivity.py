"""Issue 23: how much force-tracking error a wobbling command makes in contact. Prints JSON.

    python tools/contact_sensitivity.py [--task drawer] [--seeds 0 1 2 3 4 | --split dev --trials 20] [--hold 3]
                                        [--finger-rad 0 0.02 0.05 0.1] [--pd-mm 1 2 5]
                                        [--admittance FIELD=VALUE ...] [--out FILE]

The scripted demonstrator of ``--task`` runs on its own world seeds, in admittance mode, through the one
execution path. During its force phase (the drawer's steady pull) every executed point gets a piecewise-constant
random offset, a fresh draw every ``--hold`` points (the policy's replanning interval: 3 points with temporal
ensembling), on one channel at a time:

- ``fingers``: every finger joint target + N(0, A^2) rad (A from ``--finger-rad``);
- ``pd_yz``: the desired position p_d's world y and z + N(0, A^2) (A from ``--pd-mm``, mm); the pull axis x is
  left alone, as the policy's x tracks within the paper's figure already (docs/results.md).

Each configuration reports, averaged over the seeds, the steady-pull tracking RMSE (vector and per world axis,
N), the chatter (N^2), the success count, and the size of the offsets as the evaluation's metrics see them in a
policy's rollout (``handover_finger_rad``, ``handover_pd_m`` at hand-overs every ``--hold`` points, the p_d
jitter ``pd_jitter_{x,y,z}_m``), so a trained
policy's hand-over steps (``episodes.csv`` of an ``admitdiff eval`` cell) can be read against these curves: the
error a command wobble of that size makes in the demonstrator's own contact. Amplitude 0 is the demonstrator
itself (the reference). ``--admittance`` replaces fields of the task's admittance config (as ``admitdiff eval
--admittance``, e.g. ``stiffness=[3000,100,100]`` ``damping=[550,100,100]``): whether a softer arm off the pull
axis absorbs each channel's wobble.

Small by design (5 seeds, one process, a few seconds per episode): a measurement, not an evaluation.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from admitdiff import keys  # noqa: E402
from admitdiff.cli import admittance_field  # noqa: E402
from admitdiff.evaluation.rollout import record_metrics  # noqa: E402

CHANNELS = {"fingers": keys.ACTION_FINGERS, "pd_yz": slice(1, 3)}   # the columns of the (28,) point offset
UNIT = {"fingers": 1.0, "pd_yz": 1e-3}                             # --finger-rad is rad, --pd-mm is mm
TAG = {"fingers": 1, "pd_yz": 2}                                     # separate random streams per channel
COLUMNS = ("success", "steady_rmse_n", "steady_rmse_x_n", "steady_rmse_y_n", "steady_rmse_z_n", "chatter_n2",
           "handover_finger_rad", "handover_pd_m", "pd_jitter_x_m", "pd_jitter_y_m", "pd_jitter_z_m",
           "chatter_x_n2", "chatter_y_n2", "chatter_z_n2")


def wobble(channel: str, amplitude: float, hold: int, seed: int, phase: int):
    """The point hook: an offset on ``channel``'s columns, constant over ``hold`` executed points and drawn
    afresh (N(0, amplitude^2) per column, in the point's unit) for every block, only while the demonstrator
    is in phase index ``phase``."""
    cols = CHANNELS[channel]

    def hook(step: int, point: np.ndarray, ph: int) -> np.ndarray:
        if ph != phase or amplitude == 0.0:
            return point
        rng = np.random.default_rng([seed, TAG[channel], step // hold])
        width = len(range(*cols.indices(keys.ACTION_DIM)))
        point[cols] += amplitude * rng.standard_normal(width)
        return point

    return hook


def episode(task: str, seed: int, channel: str, amplitude: float, hold: int, admittance: dict | None = None) -> dict:
    """One demonstration with the wobble -> the metrics row (``COLUMNS``)."""
    from admitdiff.demos.base import demo_class, run_episode

    cls = demo_class(task)
    phase = cls.phase_names.index(cls.force_phase)
    rec = run_episode(task, seed, point_hook=wobble(channel, amplitude, hold, seed, phase),
                      admittance_overrides=admittance)
    m = record_metrics(rec, task, hold)
    return {k: m[k] for k in COLUMNS}


def _mean(rows: list[dict]) -> dict:
    out = {}
    for k in COLUMNS:
        v = np.asarray([float(r[k]) for r in rows], np.float64)
        v = v[np.isfinite(v)]
        out[k] = int(v.sum()) if k == "success" else (float(f"{v.mean():.4g}") if v.size else None)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="drawer", choices=list(keys.TASKS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="world seeds (default 0-4)")
    ap.add_argument("--split", choices=["dev", "test"], default=None,
                    help="instead of --seeds: the world seeds of an `admitdiff eval --split SPLIT --trials N` cell "
                         "(evaluation seed 0), so the demonstrator is measured on the policy's worlds")
    ap.add_argument("--trials", type=int, default=20, help="with --split: how many of its worlds (default 20)")
    ap.add_argument("--hold", type=int, default=3, help="points per offset draw (the replanning interval)")
    ap.add_argument("--finger-rad", type=float, nargs="*", default=[0.0, 0.02, 0.05, 0.1])
    ap.add_argument("--pd-mm", type=float, nargs="*", default=[1.0, 2.0, 5.0])
    ap.add_argument("--admittance", action="append", type=admittance_field, metavar="FIELD=VALUE",
                    help="a field of the task's admittance config to replace (repeatable; value as YAML)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    a = ap.parse_args(argv)
    admittance = dict(a.admittance) if a.admittance else None
    if a.split is not None:
        from admitdiff.evaluation.rollout import evaluation_seeds

        if a.trials < 1:
            ap.error("--trials must be >= 1")
        a.seeds = evaluation_seeds(0, a.trials, a.split)
    if a.hold < 1:
        ap.error("--hold must be >= 1")
    if any(not (math.isfinite(x) and x >= 0) for x in a.finger_rad + a.pd_mm):
        ap.error("amplitudes must be finite and >= 0")
    configs = [("fingers", x) for x in a.finger_rad] + [("pd_yz", x) for x in a.pd_mm]
    result = {"task": a.task, "seeds": a.seeds, "hold_points": a.hold, "admittance_overrides": admittance,
              "configs": []}
    for channel, amp in configs:
        rows = [episode(a.task, s, channel, amp * UNIT[channel], a.hold, admittance) for s in a.seeds]
        result["configs"].append({"channel": channel, "amplitude": amp,
                                  "unit": "rad" if channel == "fingers" else "mm", **_mean(rows)})
        print(json.dumps(result["configs"][-1]), file=sys.stderr, flush=True)
    text = json.dumps(result, indent=2)
    if a.out:
        from admitdiff.fileio import atomic_write_bytes

        atomic_write_bytes(Path(a.out), (text + "\n").encode())
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
