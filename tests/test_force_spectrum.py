"""tools/force_spectrum.py and metrics.band_power / run_band_powers against closed forms: a sinusoid of
amplitude A contributes A^2 / 2 to the band holding its Hann main lobe, nothing to the others."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
from admitdiff.evaluation.metrics import band_power, run_band_powers

DT = 0.002
EDGES = [0, 9, 20, 60, 250]       # 5 Hz's main lobe (2-8 Hz bins) in the first, 40 Hz's in the third


def _sin(a, hz, n, phase=0.3):
    return a * np.sin(2 * np.pi * hz * DT * np.arange(n) + phase)


def test_band_power_splits_two_sinusoids_by_band():
    x = _sin(1.0, 5.0, 3000) + _sin(2.0, 40.0, 3000)
    assert band_power(x, DT, 0, 9) == pytest.approx(0.5, rel=0.02)
    assert band_power(x, DT, 20, 60) == pytest.approx(2.0, rel=0.02)
    assert band_power(x, DT, 9, 20) < 1e-3 and band_power(x, DT, 60, 250) < 1e-3
    assert math.isnan(band_power(x[:200], DT, 0, 9))              # shorter than the 0.5 s window


def test_run_band_powers_weights_runs_by_length():
    # run A: 1000 samples of a 40 Hz sinusoid, amplitude 2 (power 2); run B: 2000 samples, amplitude 1 (0.5)
    x = np.zeros((4000, 2))
    x[0:1000, 1] = _sin(2.0, 40.0, 1000)
    x[2000:4000, 1] = _sin(1.0, 40.0, 2000)
    mask = np.zeros(4000, bool)
    mask[0:1000] = mask[2000:4000] = True
    bp = np.array(run_band_powers(x, DT, mask, EDGES))             # (bands, columns)
    assert bp.shape == (4, 2)
    assert bp[2, 1] == pytest.approx((1000 * 2.0 + 2000 * 0.5) / 3000, rel=0.03)
    assert np.all(bp[:, 0] == 0.0) and bp[0, 1] < 1e-3
    assert run_band_powers(x, DT, np.zeros(4000, bool), EDGES) is None


def _write_cell(cell: Path):
    n = 3000
    t = np.zeros((n, 3))
    force = t.copy()
    force[:, 0] = 5.0                              # a steady 5 N pull: in contact all along
    force[:, 2] = _sin(0.5, 40.0, n)               # z chatter at 40 Hz, amplitude 0.5 N -> 0.125 N^2
    force_d = t.copy()
    force_d[:, 0] = 5.0 + _sin(1.0, 5.0, n)        # F_d wobbles at 5 Hz, 1 N -> 0.5 N^2
    pos = t + 0.4
    pos_d = pos.copy()
    pos_d[:, 1] += _sin(1e-3, 5.0, n)              # p_d's y at 5 Hz, 1 mm -> 0.5 mm^2
    pos_cmd = pos + 1e-5                           # a constant 0.01 mm lead: no power after detrending
    (cell / "traces").mkdir(parents=True)
    np.savez(cell / "traces" / "ep_1.npz", dt=DT, force=force, force_d=force_d, pos=pos, pos_d=pos_d,
             pos_cmd=pos_cmd)
    np.savez(cell / "traces" / "ep_3.npz", dt=DT, force=t, force_d=t, pos=pos, pos_d=pos, pos_cmd=pos)  # no contact


def test_tool_reports_each_signal_in_its_band_and_axis(tmp_path):
    _write_cell(tmp_path / "cell")
    out = tmp_path / "spectrum.json"
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "force_spectrum.py"), str(tmp_path / "cell"),
                        "--bands", *map(str, EDGES), "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["bands_hz"] == EDGES and res["units"]["pos_desired"] == "mm^2"
    c = res["cells"][0]
    assert (c["episodes"], c["of"]) == (1, 2)                     # the episode without contact does not count
    f, fd, pd, ce = (np.array(c[k]) for k in ("force", "force_desired", "pos_desired", "cmd_minus_pos"))
    assert f[2, 2] == pytest.approx(0.125, rel=0.03) and f.sum() == pytest.approx(0.125, rel=0.05)
    assert fd[0, 0] == pytest.approx(0.5, rel=0.03) and fd.sum() == pytest.approx(0.5, rel=0.05)
    assert pd[0, 1] == pytest.approx(0.5, rel=0.03) and pd.sum() == pytest.approx(0.5, rel=0.05)
    assert np.abs(ce).max() < 1e-8


def test_tool_refuses_a_folder_without_traces(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "force_spectrum.py"), str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "no traces" in r.stderr
