# @package _global_
# preset=test, modality=fusion: LiDAR encoder sizes (see test_lidar) and FPN width.
lidar_encoder:
  input_stride: [2, 2, 2]
  channels: [8, 16]
  blocks_per_stage: 1
  neck_scales: 2
fpn:
  out_channels: 8
scheduler:
  warmup_steps: 1
