"""A CSV logger that a resumed run continues (the one in conf/trainer/logger_csv.yaml and the pipeline's).

Lightning's ``CSVLogger`` deletes ``metrics.csv`` when it opens a version folder that already holds one, so
a run resumed into its own folder (``training.resume``) would lose every row logged before the kill. This one
keeps the file and appends, with the existing header's columns. Rows the killed run logged after its last
checkpoint stay: those steps appear twice (the resumed run logs them again).
"""

from __future__ import annotations

import csv

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.loggers import CSVLogger as _LightningCSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter


class _AppendingWriter(ExperimentWriter):
    def _check_log_dir_exists(self) -> None:
        # Lightning's writer warns and removes metrics.csv here; adopt its columns instead so save() appends.
        if self._fs.isfile(self.metrics_file_path):
            with self._fs.open(self.metrics_file_path, "r", newline="") as fh:
                header = next(csv.reader(fh), [])
            self.metrics_keys = sorted(header)


class CSVLogger(_LightningCSVLogger):
    """``lightning.pytorch.loggers.CSVLogger`` (same arguments) that appends to an existing metrics.csv."""

    @property
    @rank_zero_experiment
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _AppendingWriter(log_dir=self.log_dir)
        return self._experiment
