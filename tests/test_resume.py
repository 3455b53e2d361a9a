"""Training resume and the trainer YAMLs through the real CLI entry (``admitdiff.training.cli``).

* a fit SIGKILLed after its first checkpoint, rerun with ``--ckpt_path last``, starts at the checkpoint's step,
  ends at max_steps and logs into the same tracking run (one CSV version folder whose metrics.csv keeps the
  killed run's rows);
* every YAML of conf/trainer/ (wandb offline, CSV, TensorBoard) trains a few steps, checkpoints to
  ``<run_dir>/checkpoints`` and exports; a second fit with ``--ckpt_path last`` continues the same tracking run.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from admitdiff.training.cli import cli_main
from admitdiff.training.export import is_exported, load_policy
from admitdiff.training.resume import checkpoint_step, last_checkpoint, read_tracking
from training_helpers import LOWDIM_KEYS, make_store, tiny_config

REPO = Path(__file__).resolve().parents[1]
CKPT_EVERY = 5   # optimizer steps between resume checkpoints in these tests (conf/trainer/default.yaml: 200)


@pytest.fixture(scope="module")
def store_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("store") / "drawer"
    make_store(root, n_episodes=4, n_steps=24)
    return root


def _experiment(tmp_path: Path, store_root: Path) -> Path:
    """tiny.yaml: the tiny teacher on the synthetic store, with conf/trainer/default.yaml's trainer except a
    resume checkpoint every CKPT_EVERY steps, one log row per step and no progress bar."""
    trainer = yaml.safe_load((REPO / "conf" / "trainer" / "default.yaml").read_text())
    resume_cb = trainer["callbacks"][0]
    assert resume_cb["init_args"]["save_last"] and resume_cb["init_args"]["save_top_k"] == 0
    resume_cb["init_args"]["every_n_train_steps"] = CKPT_EVERY
    trainer.update(enable_progress_bar=False, log_every_n_steps=1, enable_model_summary=False)
    (tmp_path / "trainer.yaml").write_text(yaml.safe_dump(trainer))
    cfg = {"trainer": "trainer.yaml",
           "model": {"class_path": "admitdiff.training.modules.TeacherModule",
                     "init_args": {"policy": tiny_config(sampler="teacher").to_dict(), "optim": {"warmup_steps": 1}}},
           "data": {"data_root": str(store_root), "obs_keys": LOWDIM_KEYS, "batch_size": 8, "val_fraction": 0.25}}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _env() -> dict[str, str]:
    env = dict(os.environ, WANDB_MODE="offline", WANDB_SILENT="true")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _csv_steps(run: Path) -> list[int]:
    with open(run / "lightning_logs" / "version_0" / "metrics.csv", newline="") as fh:
        return [int(r["step"]) for r in csv.DictReader(fh) if r.get("train/loss")]


def test_sigkilled_fit_resumes_at_its_checkpoint_into_the_same_tracking_run(store_root, tmp_path):
    exp, run, max_steps = _experiment(tmp_path, store_root), tmp_path / "run", 60
    args = ["fit", "-c", str(exp), "-c", str(REPO / "conf" / "trainer" / "logger_csv.yaml"), "--run_dir", str(run),
            "--trainer.max_steps", str(max_steps), "--trainer.logger.init_args.flush_logs_every_n_steps", "1"]
    proc = subprocess.Popen([sys.executable, "-m", "admitdiff.training.cli", *args], cwd=tmp_path, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while last_checkpoint(run) is None and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate()
    assert proc.returncode == -signal.SIGKILL, f"the fit ended before the kill ({proc.returncode}): {err[-2000:]}"
    ckpt = last_checkpoint(run)
    assert ckpt == run / "checkpoints" / "last.ckpt"   # fixed by run_dir, not by a tracking run id
    step = checkpoint_step(ckpt)
    assert step > 0 and step % CKPT_EVERY == 0 and step < max_steps
    assert not is_exported(run / "export")

    cli = cli_main([*args, "--ckpt_path", "last"])    # the same command + --ckpt_path last, in this process
    assert cli.model.start_step == step               # resumed at the checkpoint's step, not 0
    assert cli.trainer.global_step == max_steps and checkpoint_step(last_checkpoint(run)) >= step
    assert [p.name for p in (run / "lightning_logs").iterdir()] == ["version_0"]       # one tracking run
    assert read_tracking(run) == {"admitdiff.training.loggers.CSVLogger": 0}
    # the killed run's rows kept (row step - 1 is logged just after the checkpoint: the kill may beat it),
    # then the resumed run's from the checkpoint's step on, in the same file
    steps = set(_csv_steps(run))
    assert set(range(step - 1)) <= steps and set(range(step, max_steps)) <= steps, sorted(steps)[:20]
    load_policy(run / "export")


@pytest.mark.parametrize("logger", [pytest.param("default", marks=pytest.mark.slow),   # wandb: ~40 s (2 processes)
                                    "logger_csv", "logger_tensorboard"])
def test_each_trainer_yaml_trains_checkpoints_exports_and_resumes(logger, store_root, tmp_path):
    exp, run = _experiment(tmp_path, store_root), tmp_path / "run"
    args = ["fit", "-c", str(exp), "--run_dir", str(run)]
    if logger != "default":
        args += ["-c", str(REPO / "conf" / "trainer" / f"{logger}.yaml")]
    if logger == "default":  # wandb: its own process each time (wandb keeps per-process state)
        for extra in ([], ["--ckpt_path", "last"]):
            res = subprocess.run([sys.executable, "-m", "admitdiff.training.cli", *args, "--trainer.max_steps",
                                  str(3 + 2 * bool(extra)), *extra], cwd=tmp_path, env=_env(), capture_output=True,
                                 text=True, timeout=600)
            assert res.returncode == 0, res.stderr[-3000:]
    else:
        cli_main([*args, "--trainer.max_steps", "3"])
        cli = cli_main([*args, "--trainer.max_steps", "5", "--ckpt_path", "last"])
        assert cli.model.start_step == 3 and cli.trainer.global_step == 5
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 5
    assert is_exported(run / "export") and load_policy(run / "export").config.sampler == "teacher"
    (version,) = read_tracking(run).values()
    if logger == "default":
        runs = sorted(p.name for p in (run / "wandb").glob("offline-run-*"))
        assert len(runs) == 2 and all(r.endswith(f"-{version}") for r in runs), runs    # one wandb run id
    else:
        assert version == 0 and [p.name for p in (run / "lightning_logs").iterdir()] == ["version_0"]
        files = {p.name for p in (run / "lightning_logs" / "version_0").iterdir()}
        if logger == "logger_csv":
            assert sorted(set(_csv_steps(run))) == [0, 1, 2, 3, 4]    # both fits' rows, one file
        else:
            assert len([f for f in files if f.startswith("events.out.tfevents")]) == 2, files


def test_pipeline_resumes_a_killed_training_instead_of_retraining(tmp_path):
    """The study's train stage (admitdiff demo, tools/reproduce.py): done = a complete export; else the same
    LightningCLI arguments + ``--ckpt_path last`` when the run dir holds a last checkpoint."""
    from admitdiff.pipeline import _has_export, _resume_args

    run = tmp_path / "runs" / "drawer" / "dp"
    assert _resume_args(run) == [] and not _has_export(run)
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "epoch=49-step=100.ckpt").write_bytes(b"")   # history only: nothing to resume
    assert _resume_args(run) == []
    (run / "checkpoints" / "last.ckpt").write_bytes(b"")
    assert _resume_args(run) == ["--ckpt_path", "last"]
    (run / "export").mkdir()
    (run / "export" / "config.json").write_text("{}")                 # config without manifest: not done
    assert not _has_export(run)


def test_an_evaluation_finished_after_the_plan_is_not_run_again(tmp_path):
    """A study plans its stages at the start; a cell completed meanwhile (another process, an earlier stage)
    is found complete when its stage comes up and left as it is (here: no export exists, so an evaluation
    would have failed), while an incomplete cell still needs its export."""
    import json

    from admitdiff.pipeline import PRESETS, run_stage

    res, logs = tmp_path / "results_test", []
    cell = res / "drawer_dp"
    cell.mkdir(parents=True)
    (cell / "summary.json").write_text(json.dumps({"trials": 2}))
    (cell / "meta.json").write_text(json.dumps({"split": "test", "admittance_overrides": {}, "execution": {
        "execute_points": 3, "export_action_horizon": 8, "blend_points": 0, "ensemble": 0.01}}))  # smoke's
    before = sorted(p.name for p in cell.iterdir())
    assert run_stage("eval", "drawer", "dp", PRESETS["smoke"], tmp_path, res, logs.append, True, split="test")
    assert "complete already" in logs[-1] and sorted(p.name for p in cell.iterdir()) == before
    # the same cell on the dev split is not complete: without an export it cannot run
    assert not run_stage("eval", "drawer", "dp", PRESETS["smoke"], tmp_path, res, logs.append, True, split="dev")
    assert "has no export" in logs[-1]


_TWO_FITS = """
import json, sys
from admitdiff.training.cli import cli_main
from admitdiff.training.resume import read_tracking
exp, a, b = sys.argv[1:4]
cli_main(["fit", "-c", exp, "--run_dir", a, "--trainer.max_steps", "3"])
cli_main(["fit", "-c", exp, "--run_dir", b, "--trainer.max_steps", "3"])
cli_main(["fit", "-c", exp, "--run_dir", a, "--trainer.max_steps", "5", "--ckpt_path", "last"])
print(json.dumps([list(read_tracking(a).values()), list(read_tracking(b).values())]))
"""


@pytest.mark.slow
def test_fits_in_one_process_each_get_their_own_wandb_run(store_root, tmp_path):
    """``admitdiff demo`` trains its five runs in one process: each must log into its own wandb run (wandb reuses
    a run left open by an earlier ``wandb.init`` in the process), and a resumed one into its first run."""
    exp, a, b = _experiment(tmp_path, store_root), tmp_path / "a", tmp_path / "b"
    res = subprocess.run([sys.executable, "-c", _TWO_FITS, str(exp), str(a), str(b)], cwd=tmp_path, env=_env(),
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    (id_a,), (id_b,) = json.loads(res.stdout.strip().splitlines()[-1])
    assert id_a != id_b
    runs_a = sorted(p.name for p in (a / "wandb").glob("offline-run-*"))
    runs_b = sorted(p.name for p in (b / "wandb").glob("offline-run-*"))
    assert len(runs_a) == 2 and all(r.endswith(f"-{id_a}") for r in runs_a), runs_a     # first fit + its resume
    assert len(runs_b) == 1 and runs_b[0].endswith(f"-{id_b}"), runs_b
