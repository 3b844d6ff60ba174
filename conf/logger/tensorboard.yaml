tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${paths.run_dir}
  name: tb
  version: ""
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.run_dir}
  name: csv
  version: ""
