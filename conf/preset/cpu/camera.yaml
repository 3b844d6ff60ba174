# @package _global_
defaults:
  - /preset/cpu/common      # the sizes every modality shares at this preset
  - _self_
# preset=cpu, modality=camera: FPN width (the backbone is the encoder= choice).
fpn:
  out_channels: 32
# 160 steps on CPU: short warm-up (the learning rates are the recipe's, conf/experiment/)
scheduler:
  warmup_steps: 16
# camera images 192 x 352 (the data preset's 96 x 176 is for LiDAR runs, whose rays go through the cameras too):
# with the stride-8 neck (fpn=stage2, the modality's) the lift reaches >= 90 % of the in-view voxels up to 32 m
data:
  world:
    image_size: [192, 352]
