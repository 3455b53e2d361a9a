"""``admitdiff fit|validate|test -c conf/experiment/<task>_<method>.yaml``: LightningCLI over our modules.

    cli_main(["fit", "-c", "conf/experiment/insertion/admitdiff_teacher.yaml"])
    cli_main(["fit", "-c", ..., "--print_config"])

The model is chosen by ``model.class_path`` (subclass mode): TeacherModule, StudentModule or DDPMModule;
the data is always ``WindowDataModule``, whose obs keys and horizons are the policy's (``use_policy``: an experiment
YAML names them once, in the model). Tracking defaults to wandb OFFLINE: ``WANDB_MODE`` is set to
``offline`` unless already set, so ``WANDB_MODE=online admitdiff fit ...`` switches a run online.

A killed fit resumes with the same command plus ``--ckpt_path last``: it loads ``<run_dir>/checkpoints/last.ckpt``
(written every ``every_n_train_steps`` by conf/trainer/default.yaml), continues at that step and logs into the
same tracking run (``training.resume``), with the world size it was started with (else a one-line error).

Several devices: ``admitdiff fit -c ... --trainer.strategy ddp --trainer.devices N`` (docs/distributed.md). Lightning's
launcher starts ranks 1..N-1 by re-running this process's command line (``sys.argv``), so while the subcommand runs
``sys.argv`` is the program plus the arguments this CLI parsed: every rank parses the same fit. Files of the run
(config.yaml, tracking.json, checkpoints, logs, the export) are written by global rank 0 only.
"""

from __future__ import annotations

import importlib
import os
import sys
from argparse import ArgumentError
from pathlib import Path
from typing import Any, Optional

import lightning as L
from jsonargparse import Namespace
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI
from lightning.pytorch.loggers import WandbLogger
from lightning.pytorch.utilities import rank_zero_info

from admitdiff.errors import UserError, one_line
from admitdiff.training import distributed, resume
from admitdiff.training.datamodule import WindowDataModule, check_data
from admitdiff.training.modules import PolicyModule


class AdmitDiffCLI(LightningCLI):
    """LightningCLI plus one top-level key, ``run_dir``: where a run writes everything (``training.resume``):
    ``trainer.default_root_dir`` (so ``ExportPolicy`` writes ``<run_dir>/export``), the ``dirpath`` of every
    ModelCheckpoint left unset (``<run_dir>/checkpoints``, whatever the logger, so ``--ckpt_path last`` finds
    the killed run's ``last.ckpt``) and the ``save_dir`` of a logger left at ``.`` or unset (wandb files under
    ``<run_dir>/wandb``, CSV/TensorBoard under ``<run_dir>/lightning_logs``). A fit that resumes a checkpoint
    continues the tracking run recorded in ``<run_dir>/tracking.json`` (same wandb id, same version folder).
    YAML has no interpolation; this keeps one experiment file = one place naming the run."""

    def add_arguments_to_parser(self, parser) -> None:
        parser.add_argument("--run_dir", type=Optional[str], default=None,
                            help="directory of this run (default_root_dir, checkpoints, logger save_dir, export)")

    def parse_arguments(self, parser, args) -> None:
        """LightningCLI's parsing, then the data checks that need no class (``datamodule.check_data``): a missing
        demonstration store (or a force-blind one for explicit ``data.obs_keys``) is refused here, before the seed,
        the trainer or a tracking run start."""
        super().parse_arguments(parser, args)
        if isinstance(args, (list, tuple)):
            sys.argv = [*sys.argv[:1], *map(str, args)]   # what Lightning's DDP launcher re-runs for ranks 1..N-1
        sub = self.config.get("subcommand")
        cfg = self.config.get(sub) if sub else self.config
        data = cfg.get("data") if cfg is not None else None
        data = data.get("init_args", data) if isinstance(data, Namespace) else None
        if data is not None and data.get("data_root"):
            check_data(data.get("data_root"), data.get("obs_keys") or ())

    def before_instantiate_classes(self) -> None:
        cfg = self.config.get(self.subcommand) if self.subcommand else self.config
        run_dir = cfg.get("run_dir")
        if run_dir:
            cfg.trainer.default_root_dir = run_dir
        self.run_root = Path(run_dir or cfg.trainer.get("default_root_dir") or os.getcwd())
        for cb in _as_list(cfg.trainer.get("callbacks")):
            init = _init_args(cb, ModelCheckpoint)
            if init is not None and init.get("dirpath") is None:
                init.dirpath = str(resume.checkpoint_dir(self.run_root))
        self.resume_from = resume.resume_checkpoint(cfg.get("ckpt_path"), self.run_root) \
            if self.subcommand == "fit" else None
        previous = resume.read_tracking(self.run_root) if self.resume_from is not None else {}
        for lg in _as_list(cfg.trainer.get("logger")):
            init = _init_args(lg)
            if init is None:
                continue
            if "save_dir" in init and init.get("save_dir") in (None, ".") and run_dir:
                init.save_dir = run_dir
            cls = _import(lg.class_path)
            _continue_tracking(cls, init, previous.get(_qualified(cls)))

    def instantiate_trainer(self, **kwargs: Any):
        """The data takes its obs keys and horizons from the instantiated policy (``WindowDataModule.use_policy``)
        and a force-blind store is refused for a policy that observes the wrench: before the trainer exists and a
        tracking run starts (Lightning creates it before the DataModule's ``setup``)."""
        if isinstance(self.datamodule, WindowDataModule) and isinstance(self.model, PolicyModule):
            self.datamodule.use_policy(self.model.policy_config)
            check_data(self.datamodule.data_root, self.datamodule.obs_keys)
        trainer = super().instantiate_trainer(**kwargs)
        if self.subcommand == "fit":
            trainer.callbacks.append(_RecordTracking(self.run_root))
        return trainer

    def before_fit(self) -> None:
        """Refuse a resume with another world size than the checkpoint's, before any rank is launched (the module
        checks again on load); say where this fit starts."""
        if self.resume_from is not None:
            world = int(self.trainer.num_nodes) * int(self.trainer.num_devices)   # known before the DDP launch
            distributed.check_world_size(resume.checkpoint_world_size(self.resume_from), world,
                                         f"the checkpoint {self.resume_from}")
            rank_zero_info(f"resuming {self.run_root} from {self.resume_from} "
                           f"(step {resume.checkpoint_step(self.resume_from)})")


class _RecordTracking(L.Callback):
    """Record the tracking run's identity (``<run_dir>/tracking.json``) for the next resume, from global rank 0, at
    ``setup``: after the DDP launch, when the ranks are known (before it, every process started on a node holds a
    trainer that calls itself rank 0, and rank 1's CSV logger would pick the next free version folder)."""

    def __init__(self, run_root: Path) -> None:
        self.run_root = run_root

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if stage == "fit" and trainer.is_global_zero and trainer.loggers:
            resume.write_tracking(self.run_root, {_qualified(type(lg)): lg.version for lg in trainer.loggers})


def _as_list(value: Any) -> list:
    if value is None or isinstance(value, bool):
        return []
    return list(value) if isinstance(value, list) else [value]


def _init_args(spec: Any, base: type | None = None) -> Namespace | None:
    """The ``init_args`` of a ``class_path`` spec (of a subclass of ``base`` when given), else None."""
    if not isinstance(spec, Namespace) or not spec.get("class_path"):
        return None
    if base is not None and not issubclass(_import(spec.class_path), base):
        return None
    if spec.get("init_args") is None:
        spec.init_args = Namespace()
    return spec.init_args


def _import(class_path: str) -> type:
    module, _, name = class_path.rpartition(".")
    return getattr(importlib.import_module(module), name)


def _qualified(cls: type) -> str:
    """The one name of a class (``lightning.pytorch.loggers.CSVLogger`` and ``...csv_logs.CSVLogger`` alike)."""
    return f"{cls.__module__}.{cls.__qualname__}"


def _continue_tracking(cls: type, init: Namespace, previous: Any) -> None:
    """Give a logger whose run identity is unset the recorded one (resume) or, for wandb, a fresh id that
    ``before_fit`` records (wandb otherwise draws its own, unrecorded)."""
    if issubclass(cls, WandbLogger):
        if init.get("id") is None and init.get("version") is None:
            init.id = str(previous) if previous is not None else resume.new_wandb_id()
    elif "version" in init and init.get("version") is None and previous is not None:
        init.version = previous


def cli_main(args: list[str] | None = None, run: bool = True) -> AdmitDiffCLI:
    """Run LightningCLI on ``args`` (default: the command line). A bad argument or config field (jsonargparse's
    ``ArgumentError``) becomes a one-line :class:`UserError`. ``sys.argv`` is hidden while ``args`` are given,
    so LightningCLI does not warn that it got both (``admitdiff demo`` calls this in-process)."""
    os.environ.setdefault("WANDB_MODE", "offline")
    saved = sys.argv
    if args is not None:
        sys.argv = saved[:1]
    wandb_before = _active_wandb_run()
    try:
        return AdmitDiffCLI(
            model_class=PolicyModule, datamodule_class=WindowDataModule, subclass_mode_model=True,
            args=args, run=run, seed_everything_default=0, auto_configure_optimizers=False,
            save_config_kwargs={"overwrite": True},
            parser_kwargs={"parser_mode": "yaml", "exit_on_error": False},
        )
    except ArgumentError as e:
        raise UserError(f"{one_line(e)} (see admitdiff {args[0] if args else 'fit'} --help)") from e
    finally:
        sys.argv = saved
        if run:
            _finish_wandb_run(wandb_before)


def _active_wandb_run():
    wandb = sys.modules.get("wandb")   # never imported here: only a run that used it has one
    return getattr(wandb, "run", None) if wandb is not None else None


def _finish_wandb_run(before) -> None:
    """Close the wandb run this call started. wandb keeps one run per process and a later ``wandb.init`` (the
    next training of ``admitdiff demo``, which trains its five runs in one process) would otherwise REUSE it:
    every run of a study logged into the first one's run and recorded its id for resuming."""
    run = _active_wandb_run()
    if run is not None and run is not before:
        sys.modules["wandb"].finish()


def fit_main(args: list[str] | None = None) -> AdmitDiffCLI:
    """``cli_main(["fit", *args])``."""
    return cli_main(["fit", *(args or [])])


if __name__ == "__main__":
    cli_main()
