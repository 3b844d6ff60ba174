# @package _global_
# preset=cpu, modality=fusion: LiDAR encoder sizes (see cpu_lidar) and FPN width.
lidar_encoder:
  input_stride: [4, 4, 4]
  channels: [16, 32, 64]
fpn:
  out_channels: 32
# 160 steps on CPU: short warm-up, 5x the paper's learning rate
task:
  optimizer:
    lr: 1.0e-3
scheduler:
  warmup_steps: 16
