# Replace wandb by CSV files: admitdiff fit -c conf/experiment/<x>.yaml -c conf/trainer/logger_csv.yaml
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: null         # null: the CLI uses run_dir
