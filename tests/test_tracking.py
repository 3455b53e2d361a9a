"""Evaluation results in the dashboards (admitdiff.evaluation.tracking): what goes in comes back out through
each backend's own reader (TensorBoard's EventAccumulator; wandb's protobuf records of the offline run file;
the CSV module), and the numbers are the hand-computed ones."""

from __future__ import annotations

import csv
import json
import math
import struct

import numpy as np
import pytest

from admitdiff.evaluation.results import atomic_write_json, write_episodes_csv, write_traces
from admitdiff.evaluation.tracking import log_evaluation

SUCCESS = [True, True, True, False]          # 3 of 4


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def _cell(root, task="drawer", method="admitdiff"):
    """A results folder as `admitdiff eval` writes it: 4 episodes, contact force 5 N (+/- a sine)."""
    run = root / f"{task}_{method}"
    rows = []
    dt = 0.002
    for i, ok in enumerate(SUCCESS):
        t = np.arange(500) * dt
        f = np.zeros((500, 3))
        f[:, 0] = 5.0 + np.sin(2 * np.pi * t)
        write_traces(run / "traces" / f"ep_{i}.npz", dt, force=f, force_d=np.full((500, 3), 5.0),
                     pos=np.zeros((500, 3)), pos_d=np.zeros((500, 3)), pos_cmd=np.zeros((500, 3)))
        rows.append({"seed": i, "success": ok, "duration_s": 1.0, "force_mean_n": 5.0, "force_std_n": 0.7,
                     "force_peak_n": 6.0, "tracking_rmse_n": 0.7, "jerk_rms": 1.0, "latency_ms_p50": 2.0})
    write_episodes_csv(run / "episodes.csv", rows)
    atomic_write_json(run / "meta.json", {"task": task, "method": method, "mode": "admittance", "trials": 4})
    return run


def _wandb_history(run_file) -> dict:
    """Key -> JSON value of every history item in a wandb run file (LevelDB-log framing of wandb's protobuf
    ``Record`` messages; wandb 0.31 has no offline reader of its own)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = run_file.read_bytes()
    assert data[:4] == b":W&B"
    block, pos, out, buf = 32768, 7, {}, b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:
            pos += block - pos % block
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        pos += 7
        chunk, pos = data[pos:pos + length], pos + length
        if kind in (1, 4):                       # FULL, LAST
            rec = pb.Record()
            rec.ParseFromString(buf + chunk)
            buf = b""
            if rec.WhichOneof("record_type") == "history":
                out.update({it.key or "/".join(it.nested_key): json.loads(it.value_json) for it in rec.history.item})
        elif kind in (2, 3):                     # FIRST, MIDDLE
            buf += chunk
    return out


def test_tensorboard_holds_the_success_interval_and_the_plots(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _cell(tmp_path / "res")
    folder = log_evaluation([tmp_path / "res"], backend="tensorboard", save_dir=tmp_path / "trk", name="t")
    ea = EventAccumulator(str(folder), size_guidance={"images": 0})
    ea.Reload()
    val = {tag: ea.Scalars(tag)[0].value for tag in ea.Tags()["scalars"]}
    lo, hi = _wilson(3, 4)
    assert val["eval/drawer/admitdiff/success_rate"] == pytest.approx(0.75)
    assert val["eval/drawer/admitdiff/success_lo"] == pytest.approx(lo, abs=1e-6)
    assert val["eval/drawer/admitdiff/success_hi"] == pytest.approx(hi, abs=1e-6)
    assert val["eval/drawer/admitdiff/force_mean_n"] == pytest.approx(5.0)
    (img,) = ea.Images("eval/drawer_force_tracking")
    assert img.width > 100 and img.height > 100


def test_wandb_offline_run_holds_the_scalars_and_the_images(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    _cell(tmp_path / "res")
    _cell(tmp_path / "res", method="dp")
    folder = log_evaluation([tmp_path / "res"], backend="wandb", save_dir=tmp_path / "trk", name="w")
    (run_file,) = folder.glob("run-*.wandb")
    hist = _wandb_history(run_file)
    assert hist["eval/drawer/admitdiff/success_rate"] == pytest.approx(0.75)
    assert hist["eval/drawer/dp/trials"] == 4
    box = hist["eval/force_boxes/path"]
    assert hist["eval/force_boxes/_type"] == "image-file"
    assert (folder / "files" / box).is_file()


def test_csv_backend_and_bad_input(tmp_path):
    from admitdiff.errors import UserError

    _cell(tmp_path / "res")
    folder = log_evaluation([tmp_path / "res"], backend="csv", save_dir=tmp_path / "trk", name="c")
    with open(folder / "metrics.csv") as f:
        rows = {r["metric"]: float(r["value"]) for r in csv.DictReader(f)}
    assert rows["eval/drawer/admitdiff/success_rate"] == pytest.approx(0.75)
    assert log_evaluation([tmp_path / "res"], backend="none", save_dir=tmp_path / "x") is None
    with pytest.raises(UserError, match="backend"):
        log_evaluation([tmp_path / "res"], backend="mlflow", save_dir=tmp_path / "x")
    with pytest.raises(UserError, match="no evaluation results"):
        log_evaluation([tmp_path / "empty"], backend="csv", save_dir=tmp_path / "x")
