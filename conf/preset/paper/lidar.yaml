# @package _global_
defaults:
  - /preset/paper/common      # the sizes every modality shares at this preset
  - _self_
# preset=paper, modality=lidar: the official LiDAR encoder (sparse 1440 x 1440 x 40 input grid, levels
# (16, 32, 64, 128) with two basic blocks each, a 1x1x1 conv of the last level to 256 channels on the unified grid,
# then the dense 3D stage with its official sizes, conf/dense3d/second3d.yaml). Input: 5 point channels
# x, y, z, intensity, sweep time lag (the paper preset's data has 10 sweeps).
encoder:
  in_channels: 5
  input_stride: [8, 8, 8]
  channels: [16, 32, 64, 128]
  blocks_per_stage: 2
  neck_scales: 1
  out_channels: 256
branches:   # the official pts_voxel_layer (uvtr_lidar_vs0.075_pretrain.py): 10 points per voxel, 120k / 160k voxels
  lidar:
    max_points_per_voxel: 10
    max_voxels: [120000, 160000]
