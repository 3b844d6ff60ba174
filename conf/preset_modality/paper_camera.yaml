# @package _global_
# preset=paper, modality=camera: FPN width (the backbone is the encoder= choice).
fpn:
  out_channels: 128
