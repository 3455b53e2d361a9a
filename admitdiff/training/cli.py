"""``admitdiff fit|validate|test -c conf/experiment/<task>/<method>.yaml``: LightningCLI over our modules.

    cli_main(["fit", "-c", "conf/experiment/insertion/admitdiff_teacher.yaml"])
    cli_main(["fit", "-c", ..., "--print_config"])

The model is chosen by ``model.class_path`` (subclass mode): TeacherModule, StudentModule or DDPMModule;
the data is always ``WindowDataModule``. Tracking defaults to wandb OFFLINE: ``WANDB_MODE`` is set to
``offline`` unless already set, so ``WANDB_MODE=online admitdiff fit ...`` switches a run online.
"""

from __future__ import annotations

import os
from typing import Optional

from jsonargparse import Namespace
from lightning.pytorch.cli import LightningCLI

from admitdiff.training.datamodule import WindowDataModule
from admitdiff.training.modules import PolicyModule


class AdmitDiffCLI(LightningCLI):
    """LightningCLI plus one top-level key, ``run_dir``: where a run writes everything. When set it becomes
    ``trainer.default_root_dir`` (so ``ExportPolicy`` writes ``<run_dir>/export``) and the ``save_dir`` of a
    logger that leaves it unset (wandb files under ``<run_dir>/wandb``, checkpoints under
    ``<run_dir>/<project>/<run id>/checkpoints``). YAML has no interpolation; this keeps one experiment
    file = one place naming the run."""

    def add_arguments_to_parser(self, parser) -> None:
        parser.add_argument("--run_dir", type=Optional[str], default=None,
                            help="directory of this run (default_root_dir, logger save_dir, export)")

    def before_instantiate_classes(self) -> None:
        cfg = self.config.get(self.subcommand) if self.subcommand else self.config
        run_dir = cfg.get("run_dir")
        if not run_dir:
            return
        cfg.trainer.default_root_dir = run_dir
        logger = cfg.trainer.get("logger")
        for lg in logger if isinstance(logger, list) else [logger]:
            init = lg.get("init_args") if isinstance(lg, Namespace) else None
            if init is not None and "save_dir" in init and init.get("save_dir") in (None, "."):
                init.save_dir = run_dir


def cli_main(args: list[str] | None = None, run: bool = True) -> AdmitDiffCLI:
    os.environ.setdefault("WANDB_MODE", "offline")
    return AdmitDiffCLI(
        model_class=PolicyModule, datamodule_class=WindowDataModule, subclass_mode_model=True,
        args=args, run=run, seed_everything_default=0, auto_configure_optimizers=False,
        save_config_kwargs={"overwrite": True},
        parser_kwargs={"parser_mode": "yaml"},
    )


def fit_main(args: list[str] | None = None) -> AdmitDiffCLI:
    """``cli_main(["fit", *args])``."""
    return cli_main(["fit", *(args or [])])


if __name__ == "__main__":
    cli_main()
