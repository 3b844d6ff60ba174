# @package _global_
# preset=paper, modality=lidar: the LiDAR encoder's sizes for this preset.
encoder:
  input_stride: [8, 8, 8]
  channels: [16, 32, 64, 128]
  out_channels: 256
