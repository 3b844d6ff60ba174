# Weights & Biases (optional package: pip install wandb), offline by default: no account or network needed,
# `wandb sync <run>/wandb/offline-run-*` uploads later; logger.wandb.offline=false logs online.
# The CSV logger runs beside it (csv/metrics.csv, appended across resumes).
wandb:
  _target_: unipad.loggers.wandb_logger.wandb_logger
  save_dir: ${paths.run_dir}
  project: unipad
  name: null        # W&B run name (null: W&B picks one)
  offline: true
csv:
  _target_: unipad.loggers.csv_logger.AppendingCSVLogger
  save_dir: ${paths.run_dir}
  name: csv
  version: ""
