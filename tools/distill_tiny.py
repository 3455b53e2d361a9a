"""Over-fitting check of the CTM student at a longer budget than the test suite's, as JSON.

    python tools/distill_tiny.py [--teacher-steps 1000] [--student-steps 1600] [--every 200] [--out F.json]

The same tiny fixed set as tests/test_training.py: 4 windows of synthetic episodes
(``admitdiff.data.synthetic``), a CPU-sized low-dim policy; the EDM ``TeacherModule`` is fitted first, then
the ``StudentModule`` is distilled from its export, both through ``lightning.Trainer.fit``. Every
``--every`` student steps it records, with fixed noise (``admitdiff.training.diagnostics``):

* ``gap``: MSE of the one-step jump sigma_max -> sigma_min vs the teacher's own 40-step Heun ODE solve from
  the same noise (the distillation error against a fixed reference);
* ``sampled_mse``: one-step samples vs the windows' ground truth;
* ``loss`` (L_cons), ``ctm`` (L_CTM) and ``dsm`` (L_DSM): the training loss and its two terms.

Prints (and with ``--out`` writes) {"config", "teacher", "student": [{"step", ...}], "ratios", "wall_s"};
``ratios`` are first / last. The teacher's ``sampled_mse`` is its own sampler's at this tiny config's
``edm.num_steps`` = 4 Heun steps (coarse from sigma_max = 80; the reference ODE above uses 40). Takes ~8 min on 2 CPU cores at the defaults.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

import lightning as L
import torch

from admitdiff.data.synthetic import make_store
from admitdiff.fileio import atomic_write_bytes
from admitdiff.training.datamodule import WindowDataModule
from admitdiff.training.diagnostics import (distillation_gap, fixed_loader, module_loss, sampled_mse,
                                           tiny_policy_config)
from admitdiff.training.modules import OptimConfig, StudentModule, TeacherModule


def _trainer(steps: int, callbacks=()) -> L.Trainer:
    return L.Trainer(max_steps=steps, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                     enable_model_summary=False, limit_val_batches=0, accelerator="cpu", callbacks=list(callbacks))


def _student_row(module: StudentModule, batch, step: int, t0: float) -> dict:
    row = {"step": step, "gap": distillation_gap(module, batch), "sampled_mse": sampled_mse(module.online, batch)}
    row.update({k: module_loss(module, batch, k) for k in ("loss", "ctm", "dsm")})
    row["t_s"] = round(time.perf_counter() - t0, 1)
    return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items()}


def _parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--teacher-steps", type=int, default=1000)
    ap.add_argument("--student-steps", type=int, default=1600)
    ap.add_argument("--every", type=int, default=200)
    ap.add_argument("--lr", type=float, default=3e-3, help="peak learning rate of both (cosine, 10 warm-up steps)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    for name in ("teacher_steps", "student_steps", "every", "threads"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    return args


def main() -> None:
    args = _parse_args()
    torch.set_num_threads(args.threads)
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    t0 = time.perf_counter()

    tmp = Path(tempfile.mkdtemp(prefix="distill_tiny_"))
    make_store(tmp / "drawer", n_episodes=4, n_steps=24)
    cfg = tiny_policy_config(sampler="teacher")               # the tests' CPU-sized low-dim policy
    dm = WindowDataModule(str(tmp / "drawer"), batch_size=16, val_fraction=0.25)
    dm.use_policy(cfg)                                        # the windows of the policy
    dm.setup("fit")
    n = dm.train_buffer.num_windows
    windows = list(range(0, n, n // 4))[:4]                  # 4 windows of the training split
    optim = OptimConfig(lr=args.lr, warmup_steps=10)

    torch.manual_seed(args.seed)
    t_batch = dm.train_buffer.windows(torch.tensor(windows * 16))           # (64,) windows
    teacher = TeacherModule(cfg, optim=optim)
    teacher.fit_stats(dm.stats)
    t_before = module_loss(teacher, t_batch)
    _trainer(args.teacher_steps).fit(teacher, train_dataloaders=fixed_loader(t_batch, args.teacher_steps))
    teacher_row = {"steps": args.teacher_steps, "loss_before": round(t_before, 5),
                   "loss_after": round(module_loss(teacher, t_batch), 5),
                   "sampled_mse": round(sampled_mse(teacher.online, t_batch), 5), "t_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps({"teacher": teacher_row}), flush=True)
    export = teacher.export(tmp / "teacher_export")

    torch.manual_seed(args.seed)
    s_batch = dm.train_buffer.windows(torch.tensor(windows * 4))            # (16,): the student step costs ~4 network passes
    student = StudentModule(str(export), optim=optim)
    student.fit_stats(dm.stats)
    rows = [_student_row(student, s_batch, 0, t0)]
    print(json.dumps(rows[-1]), flush=True)

    class Probe(L.Callback):
        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
            step = trainer.global_step
            if step % args.every == 0 or step == args.student_steps:
                was = module.training
                rows.append(_student_row(module, s_batch, step, t0))
                print(json.dumps(rows[-1]), flush=True)
                module.train(was)

    _trainer(args.student_steps, [Probe()]).fit(student, train_dataloaders=fixed_loader(s_batch, args.student_steps))
    first, last = rows[0], rows[-1]
    ratios = {k: round(first[k] / last[k], 2) for k in ("gap", "sampled_mse", "loss", "ctm", "dsm") if last[k] > 0}
    out = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
           "teacher": teacher_row, "student": rows, "ratios": ratios, "wall_s": round(time.perf_counter() - t0, 1)}
    text = json.dumps(out, indent=2)
    print(text)
    if args.out is not None:
        atomic_write_bytes(args.out, (text + "\n").encode())


if __name__ == "__main__":
    main()
