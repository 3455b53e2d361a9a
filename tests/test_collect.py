"""`admitdiff collect`: killed with SIGKILL mid-episode, the store holds whole episodes; a rerun completes."""

import json
import signal
import subprocess
import sys
import time

import pytest

from admitdiff.data import EpisodeStore

pytestmark = pytest.mark.mujoco


def _collect(out, n):
    return [sys.executable, "-m", "admitdiff.cli", "collect", "--task", "drawer", "--episodes", str(n), "--out", str(out)]


def test_sigkill_then_resume(tmp_path):
    out = tmp_path / "drawer"
    proc = subprocess.Popen(_collect(out, 3), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    # wait until the first episode is published, then kill while the second one is being simulated
    while time.time() < deadline:
        if (out / "manifest.json").exists() and EpisodeStore.open(out).num_episodes >= 1:
            break
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    store = EpisodeStore.open(out)
    n = store.num_episodes
    assert 1 <= n < 3
    for i in range(n):  # every stored episode is whole and loads (hash-checked)
        ep = store.episode(i)
        assert ep.batch_size[0] == store.episode_length(i)
    done = subprocess.run(_collect(out, 3), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout[done.stdout.index("{"):])
    assert summary["already"] == n and summary["episodes"] == 3
    store = EpisodeStore.open(out)
    seeds = sorted(store.episode_meta(i)["seed"] for i in range(store.num_episodes))
    assert seeds == [0, 1, 2]  # resumed where it stopped, no seed twice
    assert (out / "stats.safetensors").is_file()
    store.verify()


def test_bad_collect_arguments():
    from admitdiff.demos.collect import CollectConfig

    with pytest.raises(ValueError, match="choices"):
        CollectConfig(task="pour")
    with pytest.raises(ValueError, match="episodes"):
        CollectConfig(task="drawer", episodes=0)
