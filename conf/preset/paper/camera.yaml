# @package _global_
defaults:
  - /preset/paper/common      # the sizes every modality shares at this preset
  - _self_
# preset=paper, modality=camera: the official camera recipe's sizes (the backbone is the encoder= choice;
# the paper experiments pick fpn=stage4 and view_transform=lss_aspp_official).
fpn:
  out_channels: 256       # 768 -> 256 (official)
