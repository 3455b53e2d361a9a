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
    # ask for many more episodes than the kill can let finish: an episode takes about a second, so on
    # a fast machine a small target could be done before the signal lands (a race CI once lost)
    target = 40
    proc = subprocess.Popen(_collect(out, target), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    # wait until the first episode is published, then kill while a later one is being simulated
    while time.time() < deadline:
        if (out / "manifest.json").exists() and EpisodeStore.open(out).num_episodes >= 1:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    store = EpisodeStore.open(out)
    n = store.num_episodes
    assert 1 <= n < target
    for i in range(n):  # every stored episode is whole and loads (hash-checked)
        ep = store.episode(i)
        assert ep.batch_size[0] == store.episode_length(i)
    # resume to one episode past the killed run (the rest of the 40 would only cost time)
    done = subprocess.run(_collect(out, n + 1), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout[done.stdout.index("{"):])
    assert summary["already"] == n and summary["episodes"] == n + 1
    store = EpisodeStore.open(out)
    seeds = sorted(store.episode_meta(i)["seed"] for i in range(store.num_episodes))
    assert seeds == list(range(n + 1))  # resumed where it stopped, no seed twice
    assert (out / "stats.safetensors").is_file()
    store.verify()


def test_bad_collect_arguments():
    from admitdiff.demos.collect import CollectConfig

    with pytest.raises(ValueError, match="choices"):
        CollectConfig(task="pour")
    with pytest.raises(ValueError, match="episodes"):
        CollectConfig(task="drawer", episodes=0)
