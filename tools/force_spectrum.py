"""Issue 23: where in frequency the contact force, the command and its tracking carry their power. Prints JSON.

    python tools/force_spectrum.py CELL [CELL ...] [--bands 0 2 5 13 75 250] [--window 0.5] [--out FILE]

Each CELL is an ``admitdiff eval`` results folder (its ``traces/ep_<seed>.npz``: 500 Hz world-frame traces). For
every episode the contact runs are those of the chatter measure (|F| > 1 N, gaps under 0.1 s closed, runs at
least one Welch window long: ``evaluation.metrics.run_band_powers``); on them, per world axis and per band
``lo < f <= hi`` (Hz), the power of

- ``force``: the measured force F (N^2; the bands above 5 Hz summed over the axes are the cell's chatter),
- ``force_desired``: the policy's F_d as executed (N^2),
- ``pos_desired``: the executed desired position p_d (mm^2),
- ``cmd_minus_pos``: the admittance-shaped command minus the reached end-effector position (mm^2: how well the
  arm's servo follows its own command; near zero, a force in that band is made by the contact, not the command).

Per cell: the mean over episodes with contact (``bands_hz``, ``axes``: x, y, z; ``episodes``: how many
counted). A sinusoid of amplitude A in a band contributes A^2 / 2 to it. The readings of docs/results.md's
issue-23 sections that say "read from the traces" come from this command on the cells named there.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from admitdiff.evaluation.metrics import CHATTER_WINDOW_S, contact_mask, run_band_powers  # noqa: E402
from admitdiff.fileio import atomic_write_bytes  # noqa: E402

# signal name -> (what it is computed from in the trace file, scale to the reported unit)
SIGNALS = {"force": (("force",), 1.0), "force_desired": (("force_d",), 1.0),
           "pos_desired": (("pos_d",), 1e3), "cmd_minus_pos": (("pos_cmd", "pos"), 1e3)}
UNITS = {"force": "N^2", "force_desired": "N^2", "pos_desired": "mm^2", "cmd_minus_pos": "mm^2"}


def episode_spectrum(tr: dict, edges, window_s: float) -> dict | None:
    """One episode's band powers per signal ((bands, 3) lists), or None if it has no contact run long enough."""
    dt = float(tr["dt"])
    mask = contact_mask(tr["force"])
    out = {}
    for name, (src, scale) in SIGNALS.items():
        x = tr[src[0]].astype(np.float64) - (tr[src[1]] if len(src) > 1 else 0.0)
        bp = run_band_powers(x * scale, dt, mask, edges, window_s)
        if bp is None:
            return None
        out[name] = bp
    return out


def cell_spectrum(cell: Path, edges, window_s: float) -> dict:
    """The mean of :func:`episode_spectrum` over a results folder's episodes with contact."""
    files = sorted((cell / "traces").glob("ep_*.npz"))
    per = []
    for p in files:
        with np.load(p) as z:
            sp = episode_spectrum({k: z[k] for k in z.files}, edges, window_s)
        if sp is not None:
            per.append(sp)
    res = {"cell": str(cell), "episodes": len(per), "of": len(files)}
    for name in SIGNALS:
        res[name] = np.mean([sp[name] for sp in per], axis=0).round(6).tolist() if per else None
    return res


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cells", nargs="+", type=Path, help="admitdiff eval results folders")
    ap.add_argument("--bands", nargs="+", type=float, default=[0, 2, 5, 13, 75, 250],
                    help="band edges, Hz, increasing (the last at most Nyquist, 250 Hz)")
    ap.add_argument("--window", type=float, default=CHATTER_WINDOW_S, help="Welch window, s (the chatter's)")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    a = ap.parse_args(argv)
    if len(a.bands) < 2 or any(lo >= hi for lo, hi in zip(a.bands[:-1], a.bands[1:])):
        ap.error(f"--bands must be at least two increasing edges, got {a.bands}")
    for c in a.cells:
        if not any((c / "traces").glob("ep_*.npz")):
            ap.error(f"cell {c}: no traces/ep_*.npz in it (not an `admitdiff eval` results folder)")
    out = {"bands_hz": a.bands, "axes": ["x", "y", "z"], "units": UNITS, "window_s": a.window,
           "cells": [cell_spectrum(c, a.bands, a.window) for c in a.cells]}
    text = json.dumps(out, indent=1)
    if a.out:
        atomic_write_bytes(a.out, (text + "\n").encode())
    print(text)


if __name__ == "__main__":
    main()
