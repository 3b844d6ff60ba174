# @package _global_
defaults:
  - /preset/test/common      # the sizes every modality shares at this preset
  - _self_
# preset=test, modality=camera: FPN width (the backbone is the encoder= choice).
fpn:
  out_channels: 8
scheduler:
  warmup_steps: 1
