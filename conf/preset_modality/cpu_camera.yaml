# @package _global_
# preset=cpu, modality=camera: FPN width (the backbone is the encoder= choice).
fpn:
  out_channels: 32
