# @package _global_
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
# few steps on CPU: 10x the paper's learning rates
task:
  optimizer:
    lr: 2.0e-4
scheduler:
  max_lr: 4.0e-3     # measured best of 2e-3 / 4e-3 / 8e-3 at 160 steps (docs/benchmarks.md)
