"""`admitdiff eval`: a tiny exported policy runs 2 short episodes through a real TorchRL collector."""

import json
import subprocess
import sys

import pytest

from admitdiff.data import EpisodeStore, compute_stats
from admitdiff.models.config import DDPMConfig, EDMConfig, EncoderConfig, PolicyConfig, UNetConfig
from admitdiff.models.policy import AdmitDiffPolicy
from admitdiff.training.export import export_policy

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    store_dir = root / "drawer"
    subprocess.run([sys.executable, "-m", "admitdiff.cli", "collect", "--task", "drawer", "--episodes", "1",
                    "--out", str(store_dir)], check=True, capture_output=True, timeout=300)
    stats = compute_stats(EpisodeStore.open(store_dir), save=False)
    out = {}
    for method, sampler in (("admitdiff", "student"), ("dp", None)):
        cfg = PolicyConfig(method=method, sampler=sampler, task="drawer", cameras=(), object_state_dim=3,
                           unet=UNetConfig(down_dims=(16, 32), time_embed_dim=16),
                           encoder=EncoderConfig(lowdim_hidden_dim=16, lowdim_feature_dim=8),
                           edm=EDMConfig(num_steps=2), ddpm=DDPMConfig(num_inference_steps=2))
        pol = AdmitDiffPolicy(cfg)
        pol.set_stats(stats)
        out[method] = export_policy(pol, stats, root / f"export_{method}")
    return root, out


def _eval(policy_dir, out, *extra):
    cmd = [sys.executable, "-m", "admitdiff.cli", "eval", "--task", "drawer", "--policy", str(policy_dir),
           "--trials", "2", "--out", str(out), *extra, *(() if "--log" in extra else ("--log", "none"))]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


def test_eval_writes_results(exported, monkeypatch):
    root, pol = exported
    # short episodes: the env's time limit comes from the task config; cap it for the test
    res = _eval(pol["admitdiff"], root / "res_adm", "--mode", "admittance", "--log", "tensorboard")
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((root / "res_adm" / "summary.json").read_text())
    assert summary["trials"] == 2 and summary["method"] == "admitdiff"
    # the dashboard holds the cell's success and its plots (read back with TensorBoard's own reader)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(root / "res_adm" / "tracking" / "tensorboard" / "res_adm"), size_guidance={"images": 0})
    ea.Reload()
    (ev,) = ea.Scalars("eval/drawer/admitdiff/success_rate")
    assert ev.value == pytest.approx(summary["success_rate"])
    assert "eval/force_boxes" in ea.Tags()["images"]
    meta = json.loads((root / "res_adm" / "meta.json").read_text())
    assert all(s >= 1_000_000 for s in meta["episode_seeds"])  # no training seed reused
    assert (root / "res_adm" / "episodes.csv").read_text().count("\n") == 3
    # issue 23's columns are in every row and the summary (their values: tests/test_metrics.py)
    header = (root / "res_adm" / "episodes.csv").read_text().splitlines()[0].split(",")
    for col in ("steady_rmse_n", "chatter_n2", "force_limit_hits", "handover_pd_m", "inside_fd_n"):
        assert col in header and col in summary
    assert len(list((root / "res_adm" / "traces").glob("ep_*.npz"))) == 2
    # how each episode ended: an untrained policy never opens the drawer, which has no failure that ends an
    # episode, so both ran to the time limit
    outcomes = [line.split(",")[header.index("outcome")] for line in
                (root / "res_adm" / "episodes.csv").read_text().splitlines()[1:]]
    assert outcomes == ["time-out", "time-out"] and summary["outcomes"] == {"time-out": 2}
    assert meta["split"] == "dev" and all(s % 2 == 0 for s in meta["episode_seeds"])


def test_video_cells_on_two_workers_finish(exported):
    """Two rendering workers with a video: the workers start by spawn. Forked after the probe env had made its
    EGL context, the first worker hung in its first render (the demo's cells never finished)."""
    root, pol = exported
    res = _eval(pol["admitdiff"], root / "res_video", "--workers", "2", "--video", "--seconds", "1")
    assert res.returncode == 0, res.stderr[-3000:]
    assert json.loads((root / "res_video" / "summary.json").read_text())["trials"] == 2
    assert len(list((root / "res_video" / "videos").glob("ep_*.mp4"))) == 2   # the first episode of each env


def test_wo_fc_label_and_incompatible_policy(exported):
    root, pol = exported
    res = _eval(pol["admitdiff"], root / "res_wo", "--mode", "position", "--trials", "1")
    assert res.returncode == 0, res.stderr[-3000:]
    assert json.loads((root / "res_wo" / "summary.json").read_text())["method"] == "admitdiff_wo_fc"
    # a drawer policy on the door: refused before any episode, nothing written
    res = subprocess.run([sys.executable, "-m", "admitdiff", "eval", "--task", "door", "--policy", str(pol["dp"]),
                          "--out", str(root / "res_bad")], capture_output=True, text=True, timeout=600)
    assert res.returncode == 2 and "task" in res.stderr and "door" in res.stderr, res.stderr[-3000:]
    assert not (root / "res_bad").exists()


def test_dp_sampled_with_ddim_from_the_command_line(exported):
    """The same DP export sampled with 4 deterministic DDIM steps: recorded in meta.json; refused for a
    policy that does not sample with DDPM."""
    root, pol = exported
    res = _eval(pol["dp"], root / "res_ddim", "--mode", "position", "--trials", "1", "--seconds", "0.5",
                "--dp-inference", "ddim", "--num-steps", "4")
    assert res.returncode == 0, res.stderr[-3000:]
    meta = json.loads((root / "res_ddim" / "meta.json").read_text())
    assert meta["sampler"]["ddpm"]["inference"] == "ddim" and meta["sampler"]["num_steps"] == 4
    bad = _eval(pol["admitdiff"], root / "res_bad", "--trials", "1", "--dp-inference", "ddim")
    assert bad.returncode == 2 and "not DDPM" in bad.stderr


def test_execution_options_from_the_command_line(exported):
    """Issue 23's execution options: the first 2 of the export's 8 points per chunk with ACT's ensembling; the
    episode is executed in chunks of 2 (its traces: 2 policy steps of 50 substeps per chunk) and meta.json
    records what ran; out-of-range settings are one-line errors before any episode."""
    import numpy as np

    root, pol = exported
    res = _eval(pol["admitdiff"], root / "res_ens", "--trials", "1", "--seconds", "1", "--execute-points", "2",
                "--ensemble", "0.01", "--warm-start", "0.5", "--finger-cutoff", "2", "--pos-offset", "0", "0", "-0.002")
    assert res.returncode == 0, res.stderr[-3000:]
    meta = json.loads((root / "res_ens" / "meta.json").read_text())
    assert meta["action_horizon"] == 2 and meta["execution"] == {
        "execute_points": 2, "export_action_horizon": 8, "blend_points": 0, "ensemble": 0.01, "warm_start": 0.5,
        "finger_cutoff_hz": 2.0, "pos_offset_m": [0.0, 0.0, -0.002]}
    (trace,) = (root / "res_ens" / "traces").glob("ep_*.npz")
    assert np.load(trace)["force"].shape == (10 * 50, 3)    # 1 s = 10 policy steps = 5 chunks of 2
    assert np.load(trace)["fingers_cmd_10hz"].shape == np.load(trace)["fingers_10hz"].shape == (10, 16)
    for extra, words in ((("--execute-points", "1"), "[To, Ta] = [2, 8]"), (("--execute-points", "9"), "[2, 8]"),
                         (("--ensemble", "0.01", "--blend", "1"), "not combined with blend_points"),
                         (("--blend", "8"), "blend_points must be an int in [0, 7]"),
                         (("--warm-start", "0"), "warm_start must be in (0.002, 80.0]"),
                         (("--finger-cutoff", "0"), "--finger-cutoff"),
                         (("--pos-offset", "0", "nan", "0"), "pos_offset_m must be 3 finite numbers")):
        bad = _eval(pol["admitdiff"], root / "res_bad_opts", "--trials", "1", *extra)
        assert bad.returncode == 2 and words in bad.stderr, (extra, bad.stderr[-2000:])
        assert "Traceback" not in bad.stderr
    bad = _eval(pol["dp"], root / "res_bad_opts", "--trials", "1", "--mode", "position", "--warm-start", "0.5")
    assert bad.returncode == 2 and "with the teacher or student sampler" in bad.stderr, bad.stderr[-2000:]


def test_force_limit_override_reaches_every_worker(exported):
    """``--force-limit``: the protective limit every env of the cell runs with. At 1 mN the limit acts whenever
    the hand moves (the F/T sensor reads the hand's own inertia), in both workers' episodes; ``off`` never
    triggers it; meta.json records the admittance config that ran; a bad value is one line, status 2."""
    import csv

    root, pol = exported

    def hits(out):
        with open(root / out / "episodes.csv") as f:
            return [float(r["force_limit_hits"]) for r in csv.DictReader(f)]

    res = _eval(pol["admitdiff"], root / "res_lim_low", "--workers", "2", "--seconds", "1", "--force-limit", "0.001")
    assert res.returncode == 0, res.stderr[-3000:]
    assert len(hits("res_lim_low")) == 2 and min(hits("res_lim_low")) > 0
    meta = json.loads((root / "res_lim_low" / "meta.json").read_text())
    assert meta["admittance"]["force_limit_n"] == 0.001 and meta["admittance_overrides"] == {"force_limit_n": 0.001}
    import yaml

    from admitdiff.sim.tasks.base import CONF_DIR

    task_yaml = yaml.safe_load((CONF_DIR / "drawer.yaml").read_text())["admittance"]
    assert {k: v for k, v in meta["admittance"].items() if k != "force_limit_n"} == \
        {k: v for k, v in task_yaml.items() if k != "force_limit_n"}     # the rest is the task's own
    res = _eval(pol["admitdiff"], root / "res_lim_off", "--workers", "2", "--seconds", "1", "--force-limit", "off")
    assert res.returncode == 0, res.stderr[-3000:]
    assert hits("res_lim_off") == [0.0, 0.0]
    assert json.loads((root / "res_lim_off" / "meta.json").read_text())["admittance"]["force_limit_n"] is None
    for bad_value in ("-3", "nan", "inf"):
        bad = _eval(pol["admitdiff"], root / "res_lim_bad", "--trials", "1", "--force-limit", bad_value)
        assert bad.returncode == 2 and "force" in bad.stderr.lower() and "Traceback" not in bad.stderr, bad.stderr


def test_admittance_fields_override_every_worker(exported):
    """``--admittance FIELD=VALUE``: any field of the task's admittance config in every env of the cell. The speed
    clamp bounds the command's change per 2 ms substep by max_speed_m_s * dt (the closed form of the clamp, which
    nothing in the loop overrides): at 1 mm/s every consecutive step of both workers' 500 Hz ``pos_cmd`` trace is
    within 2 um, where the task's own 0.3 m/s lets the untrained policy move faster. Per-axis gains as YAML lists
    reach meta.json; an unknown field, a malformed one and a clash with --force-limit are one line, status 2."""
    import numpy as np

    root, pol = exported

    def max_step(out):
        """The largest |pos_cmd[k+1] - pos_cmd[k]| (m) over both episodes, less the traces' storage rounding."""
        steps = []
        for f in sorted((root / out / "traces").glob("*.npz")):
            p = np.load(f)["pos_cmd"]
            rounding = np.sqrt(3) * np.spacing(np.abs(p).max().astype(p.dtype))   # one ulp per axis (float32)
            steps.append(np.linalg.norm(np.diff(p.astype(np.float64), axis=0), axis=1).max() - rounding)
        assert len(steps) == 2
        return max(steps)

    res = _eval(pol["admitdiff"], root / "res_adm_slow", "--workers", "2", "--seconds", "1",
                "--admittance", "max_speed_m_s=0.001", "--admittance", "stiffness=[3000, 1000, 1000]")
    assert res.returncode == 0, res.stderr[-3000:]
    assert max_step("res_adm_slow") <= 0.001 * 0.002 * (1 + 1e-6)
    meta = json.loads((root / "res_adm_slow" / "meta.json").read_text())
    assert meta["admittance_overrides"] == {"max_speed_m_s": 0.001, "stiffness": [3000, 1000, 1000]}
    assert meta["admittance"]["stiffness"] == [3000, 1000, 1000] and meta["admittance"]["damping"] == 550.0
    res = _eval(pol["admitdiff"], root / "res_adm_default", "--workers", "2", "--seconds", "1")
    assert res.returncode == 0, res.stderr[-3000:]
    assert max_step("res_adm_default") > 10 * 0.001 * 0.002        # the bound above is the override's, not the task's
    for extra, words in ((("--admittance", "stifness=3"), "stifness"), (("--admittance", "stiffness"), "FIELD=VALUE"),
                         (("--admittance", "stiffness=[1, 2]"), "stiffness"),
                         (("--admittance", "force_limit_n=20", "--force-limit", "30"), "both set the limit")):
        bad = _eval(pol["admitdiff"], root / "res_adm_bad", "--trials", "1", *extra)
        assert bad.returncode == 2 and words in bad.stderr and "Traceback" not in bad.stderr, (extra, bad.stderr)
