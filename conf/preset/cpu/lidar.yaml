# @package _global_
defaults:
  - /preset/cpu/common      # the sizes every modality shares at this preset
  - _self_
# preset=cpu, modality=lidar: the LiDAR encoder's sizes for this preset.
encoder:
  input_stride: [4, 4, 4]
  channels: [16, 32, 64]
  out_channels: 64
  bn_momentum: 0.1   # 160 steps: the official 0.01 leaves the eval-mode statistics near their initial values
dense3d:
  channels: [32, 64, 128]
  layers: [2, 2, 2]
  out_channels: 64
  bn_momentum: 0.1
