# Each entry is one Lightning callback; set an entry to null to drop it (callbacks.render_maps=null).
checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.run_dir}/checkpoints
  save_last: true
  save_top_k: 0
  every_n_epochs: 1
export:
  _target_: callbacks.export_stage.StageExport
  filename: pretrained.pt
  dirpath: ${paths.run_dir}
render_maps:
  _target_: callbacks.render_maps.RenderMaps
  every_n_epochs: 2
  frame: 0
  camera: 0
  downsample: 1
  chunk_rays: 8192
metrics:
  _target_: callbacks.metrics_file.MetricsFile
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
