# @package _global_
defaults:
  - /preset/test/common      # the sizes every modality shares at this preset
  - _self_
# preset=test, modality=fusion: LiDAR encoder and dense-stage sizes (as test_lidar) and FPN width.
lidar_encoder:
  input_stride: [2, 2, 2]
  channels: [8, 16]
  blocks_per_stage: 1
  neck_scales: 2
  out_channels: 16
  bn_momentum: 0.1
lidar_dense:
  channels: [8, 16]
  layers: [1, 1]
  strides: [1, 2]
  bn_momentum: 0.1
fpn:
  out_channels: 8
scheduler:
  warmup_steps: 1
