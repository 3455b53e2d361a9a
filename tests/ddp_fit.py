"""A tiny fit for tests/test_ddp.py, run as a script so that Lightning's DDP launcher can re-run it for rank 1.

    python tests/ddp_fit.py --store S --out O --module teacher|student|dp --devices N --batch B --steps K
                            [--teacher EXPORT] [--workers W] [--seed S] [--skew-seed]

Trains on CPU (``strategy="ddp"``, gloo, when N > 1) and writes, from EVERY rank, ``O/rank<r>.pt``: the
(episode, steps) identity of each window of each of its batches, its module's full state_dict after the fit
(online, EMA, the student's target network, the frozen teacher), and how many times the module exported. Rank 0
exports the EMA policy to ``O/export`` (``ExportPolicy``, as the CLI does). ``--skew-seed`` seeds rank r with
seed + r, to show that the ranks agree on the run's seed anyway (``training.distributed.shared_seed``).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

import lightning as L
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training_helpers import LOWDIM_KEYS, tiny_config  # noqa: E402

from admitdiff import keys  # noqa: E402
from admitdiff.training.callbacks import ExportPolicy  # noqa: E402
from admitdiff.training.datamodule import WindowDataModule  # noqa: E402
from admitdiff.training.modules import DDPMModule, OptimConfig, StudentModule, TeacherModule  # noqa: E402


class RecordWindows(L.Callback):
    """Per batch, the (episode, window steps) of every window this rank trains on; at the end of fit, this
    rank's file."""

    def __init__(self, out: Path) -> None:
        self.out, self.windows = out, []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.windows.append([(int(e), tuple(s)) for e, s in zip(batch[keys.EPISODE].tolist(),
                                                                batch[keys.STEP].tolist())])

    def on_fit_end(self, trainer, pl_module) -> None:
        state = {k: v.detach().cpu().clone() for k, v in pl_module.state_dict().items()}
        torch.save({"windows": self.windows, "state": state, "exports": pl_module.export_calls,
                    "world_size": trainer.world_size, "global_step": trainer.global_step},
                   self.out / f"rank{trainer.global_rank}.pt")


def build_module(kind: str, teacher: str | None, lr: float) -> L.LightningModule:
    optim = OptimConfig(lr=lr, warmup_steps=2)
    if kind == "teacher":
        return TeacherModule(tiny_config(sampler="teacher"), optim=optim, val_sample_batches=0)
    if kind == "dp":
        return DDPMModule(tiny_config(method="dp"), optim=optim, val_sample_batches=0)
    return StudentModule(teacher, optim=optim, val_sample_batches=0)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--store", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--module", choices=("teacher", "student", "dp"), default="teacher")
    p.add_argument("--teacher", default=None)
    p.add_argument("--devices", type=int, default=1)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--steps", type=int, default=6)
    p.add_argument("--workers", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skew-seed", action="store_true")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--precision", default="32-true")
    a = p.parse_args()
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    L.seed_everything(a.seed + (int(os.environ.get("LOCAL_RANK", 0)) if a.skew_seed else 0), verbose=False)
    module = build_module(a.module, a.teacher, a.lr)
    module.export_calls = 0
    export = module.export

    def counted_export(path):
        module.export_calls += 1
        return export(path)

    module.export = counted_export
    dm = WindowDataModule(a.store, LOWDIM_KEYS, batch_size=a.batch, num_workers=a.workers, val_fraction=0.25)
    trainer = L.Trainer(accelerator="cpu", devices=a.devices, strategy="ddp" if a.devices > 1 else "auto",
                        max_steps=a.steps, precision=a.precision, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=0, default_root_dir=str(out),
                        callbacks=[ExportPolicy(str(out / "export")), RecordWindows(out)])   # files after the export
    trainer.fit(module, datamodule=dm)


if __name__ == "__main__":
    main()
