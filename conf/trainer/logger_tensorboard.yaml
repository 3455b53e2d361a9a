# Replace wandb by TensorBoard: admitdiff fit -c conf/experiment/<x>.yaml -c conf/trainer/logger_tensorboard.yaml
trainer:
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: null         # null: the CLI uses run_dir
