"""Callbacks: export the EMA policy when fitting ends (safetensors + JSON, see ``training.export``)."""

from __future__ import annotations

from pathlib import Path

import lightning as L
from lightning.pytorch.utilities import rank_zero_info, rank_zero_only


class ExportPolicy(L.Callback):
    """Export ``module.ema_policy`` to ``dirpath`` (default ``<trainer.default_root_dir>/export``) at the end
    of ``fit``: a deterministic place a student config's ``teacher_path`` or an evaluation can name."""

    def __init__(self, dirpath: str | None = None) -> None:
        self.dirpath = dirpath

    def resolve_dir(self, trainer: L.Trainer) -> Path:
        return Path(self.dirpath) if self.dirpath is not None else Path(trainer.default_root_dir) / "export"

    @rank_zero_only
    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        out = pl_module.export(self.resolve_dir(trainer))
        rank_zero_info(f"exported policy to {out}")


class SimEvaluation(L.Callback):
    """Evaluate the EMA policy in simulation every ``every_n_steps`` training steps and log the cell, so a
    user sees when training stops paying (success against steps on the dashboard).

    The episodes run through the evaluation's own path (``evaluation.rollout.run_episodes``: a collector
    over ``TransformedEnv(task env, ChunkExecution)``), on the policy's task, with world seeds drawn from
    the development stream ``seed`` (keep it apart from the seeds of the final tables).

    Args:
        every_n_steps (int): evaluate after every this many optimizer steps (and never at step 0).
        trials (int): episodes per evaluation (a few: each costs up to the task's time limit).
        seed (int): the seed of the world-seed stream (``EPISODE_SEED_MIN + 1000 * seed``).
        mode (str, optional): ``admittance`` or ``position``; default ``admittance`` for a policy that
            predicts force and ``position`` for one that does not (DP, CP).
        workers (int): parallel envs (1: in the training process).

    Logged (``sim_eval/``): ``success_rate``, ``wilson_low``, ``wilson_high``, ``force_mean_n``,
    ``force_peak_n``, ``duration_s``, against the trainer's global step.

    Example (YAML, under ``trainer.callbacks``)::

        - class_path: admitdiff.training.callbacks.SimEvaluation
          init_args: {every_n_steps: 2000, trials: 4}
    """

    METRICS = ("success_rate", "force_mean_n", "force_peak_n", "duration_s")

    def __init__(self, every_n_steps: int, trials: int = 4, seed: int = 7, mode: str | None = None,
                 workers: int = 1) -> None:
        from admitdiff.sim.executor import MODES

        if every_n_steps < 1 or trials < 1 or workers < 1:
            raise ValueError(f"SimEvaluation: every_n_steps, trials and workers must be >= 1, got "
                             f"{every_n_steps}, {trials}, {workers}")
        if mode is not None and mode not in MODES:
            raise ValueError(f"SimEvaluation.mode: unknown execution mode {mode!r}; choices are {list(MODES)}")
        self.every_n_steps, self.trials, self.seed, self.mode, self.workers = every_n_steps, trials, seed, mode, workers
        self.history: list[dict] = []

    @rank_zero_only
    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch, batch_idx) -> None:
        step = trainer.global_step
        if step > 0 and step % self.every_n_steps == 0:
            summary = self.evaluate(pl_module.ema_policy)
            self.history.append({"step": step, **summary})
            values = {f"sim_eval/{k}": float(summary[k]) for k in self.METRICS}
            values["sim_eval/wilson_low"], values["sim_eval/wilson_high"] = (float(x) for x in summary["wilson95"])
            # straight to the loggers: self.log's on_step values are kept only every log_every_n_steps
            for logger in trainer.loggers:
                logger.log_metrics(values, step=step)

    def evaluate(self, policy) -> dict:
        """The summary (``evaluation.results.summarize``) of ``trials`` episodes of ``policy``."""
        from admitdiff import keys
        from admitdiff.evaluation.results import summarize
        from admitdiff.evaluation.rollout import episode_record, run_episodes

        cfg = policy.config
        spec = cfg.obs_spec()
        cams = tuple(c for c in keys.CAMERAS if keys.CAMERA_KEYS[c] in spec)
        size = int(spec[keys.CAMERA_KEYS[cams[0]]][-1]) if cams else 96
        mode = self.mode or ("admittance" if policy.predicts_force else "position")
        was_training = policy.training
        try:
            episodes = run_episodes(cfg.task, policy, mode, self.trials, self.workers, self.seed, cams, size)
        finally:
            policy.train(was_training)
        return summarize([episode_record(ep, mode)[0] for ep in episodes])
