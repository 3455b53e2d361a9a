"""A user's mistake gets one line on stderr naming what was wrong, exit status 2, no traceback, and nothing
written; ``--debug`` shows the traceback. Table-driven over the bad inputs a new user makes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from admitdiff import cli
from admitdiff.sim.tasks import base as task_base


def _run(argv, capfd) -> tuple[int, str]:
    """``admitdiff <argv>`` in this process; (exit status, stderr). A bug would raise out of here."""
    try:
        rc = cli.main(list(map(str, argv)))
    except SystemExit as e:          # argparse's own exits (bad choice, bad count)
        rc = e.code
    return rc, capfd.readouterr().err


def _run_process(argv) -> tuple[int, str]:
    """``python -m admitdiff <argv>`` (LightningCLI's logging wants a process of its own); (status, stderr)."""
    r = subprocess.run([sys.executable, "-m", "admitdiff", *map(str, argv)], capture_output=True, text=True,
                       timeout=300, env={**os.environ, "WANDB_MODE": "offline"})
    return r.returncode, r.stderr


def _assert_user_error(rc: int, err: str, *names: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in names:
        assert n in lines[0], (n, lines[0])


@pytest.fixture(scope="module")
def drawer_export(tmp_path_factory):
    """A tiny, untrained drawer policy exported the normal way (its stats from a synthetic store)."""
    from admitdiff.data.synthetic import make_store
    from admitdiff.data import compute_stats
    from admitdiff.models.policy import AdmitDiffPolicy
    from admitdiff.training.diagnostics import tiny_policy_config
    from admitdiff.training.export import export_policy

    root = tmp_path_factory.mktemp("export")
    store = make_store(root / "store", n_episodes=2)
    stats = compute_stats(store, save=False)
    pol = AdmitDiffPolicy(tiny_policy_config(method="admitdiff", sampler="student"))
    pol.set_stats(stats)
    return export_policy(pol, stats, root / "export")


CASES = {
    # name: (argv with {tmp} for the scratch folder, words the line must name, paths that must not appear)
    "unknown task": (["collect", "--task", "cupboard", "--out", "{tmp}/store"], ["--task", "cupboard", "drawer"],
                     ["store"]),
    "negative episodes": (["collect", "--task", "drawer", "--episodes", "-3", "--out", "{tmp}/store"],
                          ["--episodes", "-3"], ["store"]),
    "zero trials": (["eval", "--task", "drawer", "--policy", "{tmp}/p", "--trials", "0", "--out", "{tmp}/res"],
                    ["--trials"], ["res"]),
    "unknown mode": (["eval", "--task", "drawer", "--policy", "{tmp}/p", "--mode", "impedance"], ["--mode"], []),
    "unknown preset": (["demo", "--preset", "huge", "--out", "{tmp}/demo"], ["--preset", "huge"], ["demo"]),
    "missing export": (["eval", "--task", "drawer", "--policy", "{tmp}/nothing", "--out", "{tmp}/res"],
                       ["nothing", "config.json"], ["res"]),
    "report of a missing folder": (["report", "{tmp}/nothing", "--out", "{tmp}/rep"], ["nothing"], ["rep"]),
    "report of an empty folder": (["report", "{tmp}/empty", "--out", "{tmp}/rep"], ["empty", "no evaluation results"],
                                  ["rep"]),
    "negative seed": (["collect", "--task", "drawer", "--seed", "-1", "--out", "{tmp}/store"], ["--seed"], ["store"]),
    "unknown device": (["eval", "--task", "drawer", "--policy", "{tmp}/p", "--device", "banana", "--out", "{tmp}/res"],
                       ["--device", "banana"], ["res"]),
    "a GPU with the Ray backend": (["eval", "--task", "drawer", "--policy", "{tmp}/p", "--device", "cuda:0", "--backend",
                                    "ray", "--out", "{tmp}/res"], ["--device cuda:0", "--backend local"], ["res"]),
}
if not torch.cuda.is_available():
    CASES["cuda without a GPU"] = (["eval", "--task", "drawer", "--policy", "{tmp}/p", "--device", "cuda", "--out",
                                    "{tmp}/res"], ["--device cuda", "no CUDA device"], ["res"])


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_one_line_and_status_2(case, tmp_path, capfd):
    argv, names, unwritten = CASES[case]
    (tmp_path / "empty").mkdir()
    rc, err = _run([a.replace("{tmp}", str(tmp_path)) for a in argv], capfd)
    _assert_user_error(rc, err, *names)
    for u in unwritten:
        assert not (tmp_path / u).exists(), f"{u} was written"


@pytest.mark.mujoco
def test_a_policy_for_another_task_is_refused_before_any_episode(drawer_export, tmp_path, capfd):
    rc, err = _run(["eval", "--task", "door", "--policy", drawer_export, "--out", tmp_path / "res"], capfd)
    _assert_user_error(rc, err, str(drawer_export), "door", "drawer")
    assert not (tmp_path / "res").exists()


TASK_YAML_CASES = {
    # name: (edit of the drawer task YAML, words the line must name)
    "not YAML": (lambda text, raw: text + "\n  : [unclosed\n", ["not valid YAML"]),
    "unknown field": (lambda text, raw: yaml.safe_dump({**raw, "episode_secs": 10}), ["episode_secs"]),
    "bad value": (lambda text, raw: yaml.safe_dump({**raw, "episode_seconds": -5}), ["episode_seconds", "-5"]),
    "missing param": (lambda text, raw: yaml.safe_dump({**raw, "params": {k: v for k, v in raw["params"].items()
                                                                          if k != sorted(raw["params"])[0]}}),
                      ["missing", "params"]),
}


@pytest.mark.parametrize("case", sorted(TASK_YAML_CASES))
def test_collect_refuses_a_bad_task_yaml_and_creates_no_store(case, tmp_path, capfd, monkeypatch):
    edit, names = TASK_YAML_CASES[case]
    conf = tmp_path / "conf"
    conf.mkdir()
    src = task_base.CONF_DIR / "drawer.yaml"
    text = src.read_text()
    (conf / "drawer.yaml").write_text(edit(text, yaml.safe_load(text)))
    monkeypatch.setattr(task_base, "CONF_DIR", conf)
    rc, err = _run(["collect", "--task", "drawer", "--episodes", "1", "--out", tmp_path / "store"], capfd)
    _assert_user_error(rc, err, "drawer.yaml", *names)
    assert not (tmp_path / "store").exists()


def test_the_real_command_prints_one_line_and_debug_shows_the_traceback(tmp_path):
    missing = tmp_path / "nothing"
    r = subprocess.run([sys.executable, "-m", "admitdiff", "report", str(missing)], capture_output=True, text=True)
    _assert_user_error(r.returncode, r.stderr, str(missing))
    d = subprocess.run([sys.executable, "-m", "admitdiff", "--debug", "report", str(missing)],
                       capture_output=True, text=True)
    assert d.returncode != 0 and "Traceback" in d.stderr and "UserError" in d.stderr


def test_help_shows_defaults_choices_and_version():
    out = subprocess.run([sys.executable, "-m", "admitdiff", "collect", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "{insertion,door,drawer,wipe,draw,robosuite:door,robosuite:wipe}" in out.stdout.replace("\n", "").replace(" ", "")
    assert "(default: 50)" in out.stdout
    v = subprocess.run([sys.executable, "-m", "admitdiff", "--version"], capture_output=True, text=True)
    from admitdiff import __version__
    assert v.returncode == 0 and v.stdout.strip() == f"admitdiff {__version__}"


CONF = Path(__file__).resolve().parents[1] / "conf"


def _experiment_yaml(tmp_path, edit) -> Path:
    """conf/experiment/drawer_admitdiff_teacher.yaml in tmp_path (its ../ includes made absolute), edited."""
    text = (CONF / "experiment" / "drawer_admitdiff_teacher.yaml").read_text().replace("../", f"{CONF}/")
    raw = yaml.safe_load(text)
    edit(raw)
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


FIT_CASES = {
    # name: (edit of the experiment config, extra CLI args, words the line must name)
    "unknown data field": (lambda r: r["data"].update(batch_sise=8), [], ["batch_sise"]),
    "wrong type": (lambda r: r["data"].update(batch_size="many"), [], ["batch_size"]),
    "missing store": (lambda r: r["data"].update(data_root="{tmp}/nowhere"), [], ["nowhere", "admitdiff collect"]),
}


@pytest.mark.parametrize("case", sorted(FIT_CASES))
def test_fit_refuses_a_bad_config_in_one_line(case, tmp_path):
    edit, extra, names = FIT_CASES[case]

    def fix(raw):
        edit(raw)
        raw["data"]["data_root"] = raw["data"]["data_root"].replace("{tmp}", str(tmp_path))
        raw["run_dir"] = str(tmp_path / "run")

    cfg = _experiment_yaml(tmp_path, fix)
    rc, err = _run_process(["fit", "-c", cfg, "--trainer.max_steps", "1", *extra])
    _assert_user_error(rc, err, *[n.replace("{tmp}", str(tmp_path)) for n in names])
    assert not (tmp_path / "run" / "export").exists()


def test_fit_refuses_the_wrench_of_a_force_blind_store(tmp_path):
    """An import without a wrench (``dataset import --no-force``) holds zeros there: a force-aware policy must
    not train on it."""
    from admitdiff.data import EpisodeMeta, EpisodeStore, compute_stats
    from admitdiff.data.synthetic import make_episode

    store = EpisodeStore.create(tmp_path / "blind", "drawer")
    for e in range(2):
        store.append_episode(make_episode(e, 24), EpisodeMeta(seed=e, success=True, task="drawer",
                                                              info={"source": {"force": "absent (zeros)"}}))
    compute_stats(store)

    def fix(raw):
        raw["data"].update(data_root=str(tmp_path / "blind"), obs_keys=["ee_pos", "ee_rot6d", "fingers", "wrench"])
        raw["model"]["init_args"]["policy"]["cameras"] = []
        raw["run_dir"] = str(tmp_path / "run")

    rc, err = _run_process(["fit", "-c", _experiment_yaml(tmp_path, fix), "--trainer.max_steps", "1"])
    _assert_user_error(rc, err, "without a wrench", "DP, CP")
