# @package _global_
# Tiny and fast, for tests: 16 x 16 x 4 volume, 2 training steps, no worker processes.
grid:
  pc_range: [-16.0, -16.0, -3.0, 16.0, 16.0, 3.0]
  voxel_size: [2.0, 2.0, 1.5]
budget:
  rays_per_view: 32
  rays_per_frame: 256
neck:
  out_channels: 8
renderer:
  n_samples: 16
  n_importance: 8
trainer:
  max_epochs: 1
  max_steps: 2
  log_every_n_steps: 1
  enable_model_summary: false
callbacks:
  render_maps:
    every_n_epochs: 1
