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
