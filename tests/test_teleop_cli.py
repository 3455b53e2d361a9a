"""`admitdiff teleop --device replay:<file> --record`: a recorded stream drives the sim headless and
produces a valid episode in the demonstration store."""

import json
import subprocess
import sys

import numpy as np
import pytest

from admitdiff import keys
from admitdiff.data import EpisodeStore
from admitdiff.teleop.devices import BUTTON_CLUTCH, DeviceReading, StreamWriter, grasp_preset
from admitdiff.teleop.run import force_gauge

pytestmark = pytest.mark.mujoco


def test_force_gauge():
    assert force_gauge(0.0, width=10) == "|----------|   0.0 N"
    assert force_gauge(10.0, width=10).startswith("|#####-----|")
    assert force_gauge(35.0, width=10).startswith("|##########|")  # saturates at 20 N


def test_replay_drives_sim_and_records(tmp_path):
    stream = tmp_path / "stream.jsonl"
    w = StreamWriter(stream)
    hook = grasp_preset("hook")
    for i in range(15):  # 1.5 s at 10 Hz: clutch in, move the wrist 3 cm along tracker x
        w.write(DeviceReading(wrist_pos=np.array([0.002 * i, 0.0, 0.0]), wrist_quat=np.array([1.0, 0, 0, 0]),
                              buttons={BUTTON_CLUTCH: True}, finger_targets=hook, t=0.1 * i))
    w.close()
    store_dir = tmp_path / "drawer"
    res = subprocess.run([sys.executable, "-m", "admitdiff.cli", "teleop", "--task", "drawer", "--device",
                          f"replay:{stream}", "--record", str(store_dir), "--seconds", "3"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads(res.stdout[res.stdout.index("{"):])
    assert summary["steps"] >= 10
    store = EpisodeStore.open(store_dir)
    assert store.num_episodes == 1
    ep = store.episode(0)
    assert ep[keys.ACTION].shape == (summary["steps"], keys.ACTION_DIM)
    assert store.episode_meta(0)["info"]["source"] == "teleop"
    pos = ep[keys.EE_POS].numpy()
    assert np.linalg.norm(pos[-1] - pos[0]) > 0.01  # the replayed wrist motion moved the robot
    assert "N" in res.stderr  # the terminal force gauge was shown
