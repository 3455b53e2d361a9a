"""robosuite's own tasks from the command line: ``admitdiff collect --task robosuite:wipe`` with the scripted
compliant Wipe demonstrator, ``admitdiff eval --task robosuite:wipe`` of a tiny policy end to end, the dirt
entries of Wipe's object_state against robosuite's own markers, and clear errors for what is not there."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("robosuite")

from admitdiff import keys  # noqa: E402
from admitdiff.data import EpisodeStore, compute_stats  # noqa: E402
from admitdiff.demos.base import DEMO_PHASE, make_sim, run_episode  # noqa: E402
from admitdiff.demos.robosuite_wipe import RobosuiteWipeDemonstrator  # noqa: E402
from admitdiff.envs.robosuite_env import NEXT_DIRT, WIPE_NEXT_DIRT, WIPE_PROPORTION, object_state_dim  # noqa: E402

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def sim():
    s = make_sim("robosuite:wipe")
    yield s
    s.close()


def _cli(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "admitdiff", *args], capture_output=True, text=True, timeout=timeout)


def test_dirt_ahead_is_robosuites_next_unwiped_markers(sim):
    sim.reset()
    env = sim.env
    markers = env.model.mujoco_arena.markers
    truth = np.array([sim.data.xpos[env.sim.model.body_name2id(mk.root_body)] for mk in markers])  # path order
    state = sim.object_state()
    assert state.shape == (object_state_dim("robosuite:wipe"),) == (5 + 3 * NEXT_DIRT,)
    np.testing.assert_array_equal(state[WIPE_NEXT_DIRT].reshape(NEXT_DIRT, 3), truth[:NEXT_DIRT])
    # the markers lie 5 mm apart along the path (robosuite's WipeArena.sample_path_pos step)
    np.testing.assert_allclose(np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1), 0.005, atol=1e-6)
    env.wiped_markers = [markers[0], markers[2]]          # robosuite's own state: two markers wiped
    state = sim.object_state()
    np.testing.assert_array_equal(state[WIPE_NEXT_DIRT].reshape(NEXT_DIRT, 3), truth[[1, 3, 4]])
    assert state[WIPE_PROPORTION] == pytest.approx(2 / len(markers))
    env.wiped_markers = markers[:-1]                       # one left: repeated
    np.testing.assert_array_equal(sim.dirt_ahead(NEXT_DIRT), truth[[-1, -1, -1]])
    env.wiped_markers = []


def test_wipe_demonstrator_wipes_everything_pressing_with_the_admittance_law(sim):
    rec = run_episode("robosuite:wipe", 3, sim=sim)
    assert rec.success and sim.env._check_success()       # robosuite's own criterion: all 100 markers wiped
    assert rec.meta["task"] == "robosuite:wipe" and rec.meta["info"]["failure"] is None
    man = rec.steps[DEMO_PHASE] == RobosuiteWipeDemonstrator.phase_names.index("manipulate")
    F_d = rec.steps["demo_point"][man][5:, keys.ACTION_FORCE][:, 2]      # after the 0.3 s ramp
    F = rec.steps[keys.ACTION][man][5:, keys.ACTION_FORCE][:, 2]          # measured, FORCE SIGN: pushing is +z
    assert np.all(F_d > 8.0)
    # in series with robosuite's OSC servo (k_s ~ 14-41 kN/m) the admittance law settles at F_d k_s / (k_s + K),
    # K = 2000 N/m: 0.87-0.95 of F_d (docs/robosuite.md); sliding adds friction transients
    ratio = np.median(F / F_d)
    assert 0.8 < ratio < 1.0, ratio
    # the same script in position mode ignores F_d: the force is the contact stiffness times how deep the
    # touched height lies (the filtered F/T lags the 5 cm/s descent), not F_d. Measured on seed 3: F_d 9.9 N,
    # admittance 8.2 N, position 13.7 N before position mode had the protective limits (issue 18) and 12.7 N
    # with them (the 50 N limit backs the command off at the touch-down spikes)
    rec_pos = run_episode("robosuite:wipe", 3, sim=sim, mode="position")
    man_p = rec_pos.steps[DEMO_PHASE] == RobosuiteWipeDemonstrator.phase_names.index("manipulate")
    F_pos = rec_pos.steps[keys.ACTION][man_p][5:, keys.ACTION_FORCE][:, 2]
    assert abs(np.median(F_pos) - np.median(F_d)) > 1.5 * abs(np.median(F) - np.median(F_d))
    assert np.median(F_pos) > np.median(F_d) + 2.0


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    root = tmp_path_factory.mktemp("rs_wipe")
    res = _cli("collect", "--task", "robosuite:wipe", "--episodes", "2", "--out", str(root / "store"))
    assert res.returncode == 0, res.stderr[-3000:]
    return root, json.loads(res.stdout)


def test_collect_robosuite_wipe_writes_a_store(collected):
    root, summary = collected
    store = EpisodeStore.open(root / "store")
    assert store.task == "robosuite:wipe" and store.num_episodes == 2 and summary["successes"] == 2
    ep = store.episode(0)
    assert ep[keys.OBJECT_STATE].shape[-1] == object_state_dim("robosuite:wipe")
    assert ep[keys.ACTION].shape[-1] == keys.ACTION_DIM
    assert float(ep[keys.OBJECT_STATE][-1, WIPE_PROPORTION]) == 1.0  # the last step saw every marker wiped


def test_eval_robosuite_wipe_runs_a_tiny_policy_end_to_end(collected):
    from admitdiff.models.config import EDMConfig, EncoderConfig, PolicyConfig, UNetConfig
    from admitdiff.models.policy import AdmitDiffPolicy
    from admitdiff.training.export import export_policy

    root, _ = collected
    stats = compute_stats(EpisodeStore.open(root / "store"), save=False)
    cfg = PolicyConfig(method="admitdiff", sampler="student", task="robosuite:wipe", cameras=(),
                       object_state_dim=object_state_dim("robosuite:wipe"),
                       unet=UNetConfig(down_dims=(16, 32), time_embed_dim=16),
                       encoder=EncoderConfig(lowdim_hidden_dim=16, lowdim_feature_dim=8), edm=EDMConfig(num_steps=2))
    pol = AdmitDiffPolicy(cfg)
    pol.set_stats(stats)
    export = export_policy(pol, stats, root / "export")
    for mode, method in (("admittance", "admitdiff"), ("position", "admitdiff_wo_fc")):
        res = _cli("eval", "--task", "robosuite:wipe", "--policy", str(export), "--trials", "2", "--mode", mode,
                   "--workers", "2", "--seconds", "3", "--out", str(root / method), "--log", "none")
        assert res.returncode == 0, res.stderr[-3000:]
        summary = json.loads((root / method / "summary.json").read_text())
        assert summary["trials"] == 2 and summary["task"] == "robosuite:wipe" and summary["method"] == method
        rows = (root / method / "episodes.csv").read_text().splitlines()
        header = rows[0].split(",")
        progress = [float(r.split(",")[header.index("task_progress")]) for r in rows[1:]]
        assert len(progress) == 2 and all(0.0 <= p <= 1.0 for p in progress)   # robosuite's proportion_wiped
        durations = [float(r.split(",")[header.index("duration_s")]) for r in rows[1:]]
        assert all(d <= 3.0 + 1e-9 for d in durations)                         # --seconds 3: 30 policy steps
    # the report lists robosuite's cells apart from the paper's tables
    from admitdiff.evaluation.report import report_markdown

    md = report_markdown([root / "admitdiff", root / "admitdiff_wo_fc"], root / "report")
    outside = md.split("## Outside benchmarks", 1)[1]
    assert "robosuite Wipe | AdmitDiff (ours)" in outside and "robosuite Wipe | AdmitDiff w/o FC" in outside


def test_clear_errors_for_what_is_not_there():
    res = _cli("collect", "--task", "robosuite:door", "--episodes", "1", "--out", "/tmp/never_written", timeout=300)
    assert res.returncode == 2 and "no scripted demonstrator" in res.stderr and "robosuite:wipe" in res.stderr
    res = _cli("eval", "--task", "robosuite:lift", "--policy", "x", timeout=300)
    assert res.returncode == 2 and "robosuite:wipe" in res.stderr           # argparse lists the choices
    from admitdiff.envs import make_env

    with pytest.raises(ValueError, match="no cameras"):
        make_env("robosuite:wipe", mode="admittance", action_horizon=2, cameras=("global",))


def test_a_study_of_some_methods_trains_only_the_runs_they_need(tmp_path):
    from admitdiff.errors import UserError
    from admitdiff.pipeline import PRESETS, _pending, runs_for

    assert runs_for(("admitdiff", "admitdiff_wo_fc")) == ("admitdiff_teacher", "admitdiff_student")
    assert runs_for(("dp",)) == ("dp",)
    assert runs_for(("cp", "dp")) == ("dp", "cp_teacher", "cp_student")
    with pytest.raises(UserError, match="admitdiff_wo_fc"):
        runs_for(("ppo",))
    plan = _pending(["robosuite:wipe"], PRESETS["smoke"], tmp_path, tmp_path / "results", ("collect", "train", "eval"),
                    ("admitdiff", "admitdiff_wo_fc"))
    assert [(kind, name) for _, kind, task, name in plan] == [
        ("collect", ""), ("train", "admitdiff_teacher"), ("train", "admitdiff_student"),
        ("eval", "admitdiff_wo_fc"), ("eval", "admitdiff")]
    assert {task for _, _, task, _ in plan} == {"robosuite:wipe"}
