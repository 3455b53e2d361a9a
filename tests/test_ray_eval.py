"""Evaluation on a local Ray cluster (TorchRL's RayCollector): the same episodes as the ParallelEnv path for the
same seeds, every requested episode exactly once when a worker is killed, and the CLI's --backend ray."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from admitdiff.envs.base import TRACE_KEYS
from admitdiff.evaluation import rollout
from admitdiff.evaluation.rollout import episode_record, evaluation_seeds, run_episodes

from policy_helpers import tiny_drawer_policy, tiny_drawer_stats

pytestmark = pytest.mark.mujoco
TRIALS, SECONDS, SEED = 4, 1.0, 3
# A Ray worker runs one env and the policy on one thread (Ray sets OMP_NUM_THREADS=1 for a 1-CPU actor): the
# local path with one env on one thread computes the same floats, so its episodes must be equal bit for bit.
# A ParallelEnv of 2 runs the policy batched over both envs, and a float32 forward pass over a batch of 2 rounds
# differently from two of 1 (~1e-7); the 500 Hz closed loop carries that into the traces (measured here: at most
# 1.1e-5 in an episode pressing 29 N). Wrong seeds or noise streams move them by far more (two episodes differ by
# ~1e-2 m and ~9 N).
PARALLEL_TOL = 1e-3
WALL_CLOCK = ("latency_ms_p50",)     # the only per-episode number that is a timing


def _records(episodes):
    return [episode_record(ep, "admittance", "drawer")[:2] for ep in episodes]


@pytest.fixture(scope="module")
def policy():
    return tiny_drawer_policy(4, sampler="student")   # gamma-sampling: fresh noise at every step of every chunk


@pytest.fixture(scope="module")
def one_thread_run(policy):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _records(run_episodes("drawer", policy, "admittance", TRIALS, workers=1, seed=SEED, max_seconds=SECONDS))
    finally:
        torch.set_num_threads(threads)


def _assert_identical(a, b):
    assert [r["seed"] for r, _ in a] == [r["seed"] for r, _ in b]
    for (ra, ta), (rb, tb) in zip(a, b):
        np.testing.assert_equal({k: v for k, v in ra.items() if k not in WALL_CLOCK},
                                {k: v for k, v in rb.items() if k not in WALL_CLOCK})
        for key in TRACE_KEYS:
            assert np.array_equal(ta[key], tb[key]), key


def test_ray_workers_give_the_local_paths_episodes(policy, one_thread_run):
    report = {}
    on_ray = _records(run_episodes("drawer", policy, "admittance", TRIALS, workers=2, seed=SEED, max_seconds=SECONDS,
                                   backend="ray", report=report))
    assert report == {"workers_lost": 0, "episodes_rerun": 0}
    assert [r["seed"] for r, _ in on_ray] == evaluation_seeds(SEED, TRIALS)   # the seeds the evaluation names
    _assert_identical(on_ray, one_thread_run)                                # bit for bit
    # not trivially equal: the episodes' worlds and sampled chunks differ from each other
    (_, t0), (_, t1) = on_ray[:2]
    assert np.abs(t0["trace_pos"] - t1["trace_pos"]).max() > 1e-3
    # the ParallelEnv path (policy batched over 2 envs): the same episodes up to the batch's float rounding
    parallel = _records(run_episodes("drawer", policy, "admittance", TRIALS, workers=2, seed=SEED,
                                     max_seconds=SECONDS))
    assert [r["seed"] for r, _ in parallel] == [r["seed"] for r, _ in on_ray]
    for (ra, ta), (rb, tb) in zip(on_ray, parallel):
        assert (ra["success"], ra["duration_s"], ra["outcome"]) == (rb["success"], rb["duration_s"], rb["outcome"])
        for key in ("force_mean_n", "force_peak_n", "force_std_n"):
            assert ra[key] == pytest.approx(rb[key], rel=PARALLEL_TOL, abs=PARALLEL_TOL), key
        for key in TRACE_KEYS:
            np.testing.assert_allclose(ta[key], tb[key], rtol=0, atol=PARALLEL_TOL, err_msg=key)


def _ray_collector_pids() -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and (d / "cmdline").read_bytes().startswith(b"ray::Collector"):
                pids.append(int(d.name))
        except OSError:
            pass
    return pids


def test_a_killed_worker_still_yields_every_episode_once(policy, one_thread_run, monkeypatch):
    """SIGKILL one Ray worker after the first batch arrives: the loss is reported, the unfinished episodes are
    dealt again, and the results hold each requested seed once, equal to the undisturbed run's."""
    add, killed = rollout.EpisodeAssembler.add, []

    def add_then_kill(self, batch):
        add(self, batch)
        if not killed:
            pids = _ray_collector_pids()
            assert len(pids) == 2, pids
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    monkeypatch.setattr(rollout.EpisodeAssembler, "add", add_then_kill)
    report = {}
    on_ray = _records(run_episodes("drawer", policy, "admittance", TRIALS, workers=2, seed=SEED, max_seconds=SECONDS,
                                   backend="ray", report=report))
    assert killed and report["workers_lost"] == 1 and report["episodes_rerun"] >= 1
    _assert_identical(on_ray, one_thread_run)


def test_cli_runs_several_cells_on_ray(policy, tmp_path):
    """`admitdiff eval --backend ray --study ROOT --method a,b`: one results folder per cell, recorded as Ray's."""
    from admitdiff.training.export import export_policy

    for run in ("admitdiff_student", "cp_student"):
        export_policy(policy, tiny_drawer_stats(policy.config), tmp_path / "study" / "runs" / "drawer" / run / "export")
    cmd = [sys.executable, "-m", "admitdiff.cli", "eval", "--backend", "ray", "--workers", "2", "--task", "drawer",
           "--study", str(tmp_path / "study"), "--method", "admitdiff,admitdiff_wo_fc", "--trials", "2",
           "--seconds", "0.5", "--out", str(tmp_path / "results"), "--log", "none", "--seed", str(SEED)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    for method, mode in (("admitdiff", "admittance"), ("admitdiff_wo_fc", "position")):
        meta = json.loads((tmp_path / "results" / f"drawer_{method}" / "meta.json").read_text())
        assert (meta["backend"], meta["mode"], meta["workers_lost"]) == ("ray", mode, 0)
        assert meta["episode_seeds"] == evaluation_seeds(SEED, 2)
    # a user's mistakes: one line, exit status 2
    bad = subprocess.run(cmd[:-2] + ["--address", "127.0.0.1:1"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "no Ray cluster there" in bad.stderr
    both = subprocess.run(cmd + ["--policy", "x"], capture_output=True, text=True, timeout=120)
    assert both.returncode == 2 and "--method takes the exports from a study folder" in both.stderr
