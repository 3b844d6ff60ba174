# @package _global_
# The paper's sizes (GPU): 180 x 180 x 5 volume, 0.075 x 0.075 x 0.2 m input voxels, 3072 rays x 96 samples,
# full-resolution cameras, 12 epochs.
grid:
  pc_range: [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0]
  voxel_size: [0.6, 0.6, 1.6]
budget:
  rays_per_view: 512
  rays_per_frame: 3072
renderer:
  n_samples: 72
  n_importance: 24
trainer:
  max_epochs: 12
