"""Training layer (Lightning): LightningModules, the DataModule over the episode store, EMA, export, CLI.

Imported lazily so that ``from admitdiff.training.export import load_policy`` (evaluation) does not pay
for Lightning's import.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "TeacherModule": "modules", "StudentModule": "modules", "DDPMModule": "modules", "PolicyModule": "modules",
    "OptimConfig": "modules", "load_teacher": "modules",
    "WindowDataModule": "datamodule",
    "EMA": "ema",
    "ExportPolicy": "callbacks",
    "export_policy": "export", "load_policy": "export", "check_compatible": "export", "is_exported": "export",
    "last_checkpoint": "resume",
    "cli_main": "cli", "fit_main": "cli",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"admitdiff.training.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'admitdiff.training' has no attribute {name!r}")
