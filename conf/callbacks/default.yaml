# Each entry is one Lightning callback; set an entry to null to drop it (callbacks.render_maps=null).
checkpoint:   # a ModelCheckpoint that also rewrites last.ckpt every K steps and at the end of training
  _target_: unipad.callbacks.checkpointing.LatestCheckpoint
  dirpath: ${paths.run_dir}/checkpoints
  save_last: true
  save_top_k: 0
  every_n_epochs: 1
  every_n_steps: ${checkpoint_every_n_steps}   # latest checkpoint every K optimizer steps (0 = epochs only)
  enable_version_counter: false   # always overwrite checkpoints/last.ckpt (what resume=auto reads)
best:         # opt-in: checkpoints/best.ckpt at the best validation of a logged metric so far, e.g.
  _target_: unipad.app.run.best_checkpoint   # callbacks.best.monitor=val/NDS callbacks.best.mode=max (null monitor = off)
  dirpath: ${paths.run_dir}/checkpoints
  monitor: null
  mode: null          # max | min
epochs:       # opt-in: checkpoints/epoch=E-step=S.ckpt kept every K epochs (callbacks.epochs.every_n_epochs=1; 0 = off)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint   # eval.py ckpt=RUN/checkpoints/ scores them all
  dirpath: ${paths.run_dir}/checkpoints
  every_n_epochs: 0
  save_top_k: -1
  save_last: false
  enable_version_counter: false
export:
  _target_: unipad.callbacks.export_stage.StageExport
  filename: pretrained.pt
  dirpath: ${paths.run_dir}
render_maps:   # renders/depth_*.png (GT | rendered | |error|) and rgb_*.png (input with mask | rendered | target)
  _target_: unipad.callbacks.render_maps.RenderMaps
  every_n_epochs: 2
  frame: 0
  camera: 0
  downsample: 1
  chunk_rays: 8192
  max_depth: null     # depth colour-bar top in metres (null: 98th percentile of the GT inside the volume)
  max_error: null     # |error| colour-bar top in metres (null: a quarter of the depth scale)
  panel_width: 352    # each panel upsampled (nearest, integer factor) to at least this many pixels
  dot_size: 5         # sparse GT (projected LiDAR points) drawn as dots this many output pixels wide
  sparse_fill: 4.0    # sparse GT: pixels within this many rendered pixels of points use their interpolated depth for the mask outline
metrics:
  _target_: unipad.callbacks.metrics_file.MetricsFile
progress_log:   # progress bar off (not a terminal): "epoch e/E step s/S loss .. lr .. s/step ETA .." to stdout and train.log
  _target_: unipad.callbacks.progress_log.ProgressLog
  every_n_steps: ${trainer.log_every_n_steps}   # steps between lines (0 = none); preset=cpu: 4 (a line every few s)
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
nonfinite_guard:
  _target_: unipad.callbacks.nonfinite_guard.NonFiniteGuard
  max_consecutive: ${guard.max_consecutive}
  check_gradients: ${guard.check_gradients}
resume_state:   # train-loader position and RNG states for an exact resume (keep it)
  _target_: unipad.callbacks.checkpointing.ResumeState
effective_batch:   # at the start of training: "effective batch N = data.batch_size x processes x accumulation" (warns when != expected)
  _target_: unipad.callbacks.effective_batch.EffectiveBatch
  expected: null
model_size:   # one line with the parameter count per part at the start of training (Lightning's table is off)
  _target_: unipad.callbacks.model_size.ModelSize
