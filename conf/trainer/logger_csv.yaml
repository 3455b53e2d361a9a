# Replace wandb by CSV files: admitdiff fit -c conf/experiment/<x>.yaml -c conf/trainer/logger_csv.yaml
# (<run_dir>/lightning_logs/version_N/metrics.csv; a resumed fit appends to its own version's file)
trainer:
  logger:
    class_path: admitdiff.training.loggers.CSVLogger
    init_args:
      save_dir: .            # ".": the CLI uses run_dir (a valid default: the config is checked before that)
