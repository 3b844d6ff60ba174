# CSV only: <run>/csv/metrics.csv and csv/hparams.yaml (no TensorBoard event files).
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.run_dir}
  name: csv
  version: ""
