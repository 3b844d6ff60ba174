# @package _global_
# LiDAR-only pre-training: masked points -> sparse encoder -> volume; depth loss only.
defaults:
  - override /encoder: voxelnet
  - override /mask: point_blocks
  - override /sampler: lidar_origin
  - override /scheduler: one_cycle

task:
  branches:
    lidar:
      _target_: unipad.encoders.lidar_branch.LidarBranch
      grid: ${grid}
      encoder: ${encoder}
      input_stride: ${encoder.input_stride}
      mask: ${mask}
      point_features: ${encoder.in_channels}
  loss_weights:
    depth: 10.0
    rgb: 0.0
