# Replace wandb by TensorBoard: admitdiff fit -c conf/experiment/<x>.yaml -c conf/trainer/logger_tensorboard.yaml
# (<run_dir>/lightning_logs/version_N; a resumed fit writes its events into the same version folder)
trainer:
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: .            # ".": the CLI uses run_dir (a valid default: the config is checked before that)
