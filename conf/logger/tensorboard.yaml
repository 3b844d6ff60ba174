tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${paths.run_dir}
  name: tb
  version: ""
csv:
  _target_: unipad.loggers.csv_logger.AppendingCSVLogger   # CSVLogger that appends across resumes
  save_dir: ${paths.run_dir}
  name: csv
  version: ""
