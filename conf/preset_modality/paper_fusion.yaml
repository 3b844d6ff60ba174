# @package _global_
# preset=paper, modality=fusion: LiDAR encoder sizes (see paper_lidar) and FPN width.
lidar_encoder:
  input_stride: [8, 8, 8]
  channels: [16, 32, 64, 128]
fpn:
  out_channels: 128
