# @package _global_
defaults:
  - /preset/test/common      # the sizes every modality shares at this preset
  - _self_
# preset=test, modality=lidar: the LiDAR encoder's sizes for this preset.
encoder:
  input_stride: [2, 2, 2]
  channels: [8, 16]
  blocks_per_stage: 1
  neck_scales: 2
  out_channels: 16
  bn_momentum: 0.1
dense3d:
  channels: [8, 16]
  layers: [1, 1]
  strides: [1, 2]
  out_channels: 16
  bn_momentum: 0.1
