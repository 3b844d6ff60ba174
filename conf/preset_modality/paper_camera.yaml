# @package _global_
# preset=paper, modality=camera: the official camera recipe's sizes (the backbone is the encoder= choice;
# fpn and view_transform default to stage4 / lss_aspp at this preset, see conf/modality/camera.yaml).
encoder:
  frozen_stages: 0        # stem + stage 0 frozen = the official frozen_stages=1 (mmcls counts stages to freeze;
                          # ours names the last frozen stage); meant with encoder.weights=ImageNet-1k
fpn:
  out_channels: 256       # 768 -> 256 (official)
