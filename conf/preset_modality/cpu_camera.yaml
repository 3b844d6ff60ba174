# @package _global_
# preset=cpu, modality=camera: FPN width (the backbone is the encoder= choice).
fpn:
  out_channels: 32
# 160 steps on CPU: short warm-up, 5x the paper's learning rate
task:
  optimizer:
    lr: 1.0e-3
scheduler:
  warmup_steps: 16
