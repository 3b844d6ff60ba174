# @package _global_
# preset=cpu, modality=lidar: the LiDAR encoder's sizes for this preset.
encoder:
  input_stride: [4, 4, 4]
  channels: [16, 32, 64]
  out_channels: 64
