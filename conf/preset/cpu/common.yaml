# @package _global_
# The default: a few minutes on 2 CPU cores. 64 x 64 x 4 volume of 1 m voxels over +-32 m,
# 0.25 x 0.25 x 0.375 m input voxels, 2048 rays x (48 + 16) samples, small cameras.
grid:
  pc_range: [-32.0, -32.0, -3.0, 32.0, 32.0, 3.0]
  voxel_size: [1.0, 1.0, 1.5]
budget:
  rays_per_view: 256
  rays_per_frame: 2048
renderer:
  n_samples: 48
  n_importance: 16
trainer:
  max_epochs: 10
  log_every_n_steps: 4
