# CSV only: <run>/csv/metrics.csv and csv/hparams.yaml (no TensorBoard event files).
csv:
  _target_: unipad.loggers.csv_logger.AppendingCSVLogger   # CSVLogger that appends across resumes
  save_dir: ${paths.run_dir}
  name: csv
  version: ""
