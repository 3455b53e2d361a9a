# Lightning Trainer for every experiment. accelerator/devices auto: CPU here, GPU when present; multi-GPU
# with `--trainer.strategy ddp --trainer.devices N` (data.batch_size is per device; docs/distributed.md).
accelerator: auto
devices: auto
strategy: auto
precision: 32-true
max_epochs: 400              # paper: 400 epochs per task
log_every_n_steps: 50
check_val_every_n_epoch: 10
num_sanity_val_steps: 0
logger:
  # wandb. `offline` stays false here ON PURPOSE: the CLI sets WANDB_MODE=offline unless the environment
  # already sets it, so `WANDB_MODE=online admitdiff fit ...` streams a run. Alternatives:
  # `-c conf/trainer/logger_tensorboard.yaml` or `-c conf/trainer/logger_csv.yaml` after the experiment file.
  class_path: lightning.pytorch.loggers.WandbLogger
  init_args:
    project: admitdiff
callbacks:
  # The resume point: <run_dir>/checkpoints/last.ckpt every 200 optimizer steps. The CLI sets
  # dirpath from run_dir whatever the logger, so a killed fit resumes by the same command + `--ckpt_path last`.
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      save_last: true
      save_top_k: 0
      every_n_train_steps: 200
  # The history: one checkpoint every 50 epochs, all kept, in the same folder.
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      every_n_epochs: 50
      save_top_k: -1
  - class_path: admitdiff.training.callbacks.ExportPolicy   # <run_dir>/export at the end of fit
