"""The training-time simulation evaluation: logged on the dashboard against steps, and what it logs is what
``admitdiff eval`` measures for the same weights and seeds."""

import copy
import csv
import logging

import lightning as L
import pytest
from lightning.pytorch.loggers import CSVLogger

from admitdiff.evaluation.rollout import evaluate
from admitdiff.models.config import EDMConfig
from admitdiff.training.callbacks import SimEvaluation
from admitdiff.training.datamodule import WindowDataModule
from admitdiff.training.export import export_policy
from admitdiff.training.modules import TeacherModule
from training_helpers import make_store, tiny_config

pytestmark = pytest.mark.mujoco
logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)


class Recording(SimEvaluation):
    """Keeps a copy of every policy it evaluated (the EMA moves on after the hook)."""

    def evaluate(self, policy):
        self.snapshots = getattr(self, "snapshots", []) + [copy.deepcopy(policy)]
        return super().evaluate(policy)


def test_sim_evaluation_logs_the_evaluations_numbers_every_n_steps(tmp_path):
    root = tmp_path / "drawer"
    make_store(root, n_episodes=3, n_steps=24)
    cfg = tiny_config(sampler="teacher", edm=EDMConfig(num_steps=2))
    dm = WindowDataModule(str(root), batch_size=8, val_fraction=0.34)
    dm.use_policy(cfg)
    callback = Recording(every_n_steps=2, trials=1, seed=3)
    module = TeacherModule(cfg)
    L.Trainer(max_steps=4, logger=CSVLogger(tmp_path, name="log"), callbacks=[callback], limit_val_batches=0,
              enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
              accelerator="cpu").fit(module, datamodule=dm)
    assert [h["step"] for h in callback.history] == [2, 4]
    with open(next((tmp_path / "log").glob("version_*/metrics.csv"))) as f:
        logged = [r for r in csv.DictReader(f) if r.get("sim_eval/success_rate")]
    assert [int(r["step"]) for r in logged] == [2, 4]       # success against the optimizer step
    for row, hist in zip(logged, callback.history):
        for k in SimEvaluation.METRICS:
            assert float(row[f"sim_eval/{k}"]) == pytest.approx(hist[k], rel=1e-6), k
    # the last evaluation, redone by `admitdiff eval`'s function on an export of the same weights, same seed
    export = export_policy(callback.snapshots[-1], module._stats, tmp_path / "export")
    again = evaluate("drawer", export, mode="admittance", trials=1, seed=3, out=tmp_path / "res", progress=False)
    for k in SimEvaluation.METRICS:
        assert again[k] == pytest.approx(float(logged[-1][f"sim_eval/{k}"]), rel=1e-6), k
    assert again["duration_s"] > 0 and again["force_peak_n"] >= 0


def test_sim_evaluation_refuses_bad_settings():
    with pytest.raises(ValueError, match="every_n_steps"):
        SimEvaluation(every_n_steps=0)
    with pytest.raises(ValueError, match="impedance"):
        SimEvaluation(every_n_steps=10, mode="impedance")
