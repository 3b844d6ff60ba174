# @package _global_
# preset=cpu, modality=camera: FPN width (the backbone is the encoder= choice).
fpn:
  out_channels: 32
# 160 steps on CPU: short warm-up (the learning rates are the recipe's, conf/experiment/)
scheduler:
  warmup_steps: 16
