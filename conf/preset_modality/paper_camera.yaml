# @package _global_
# preset=paper, modality=camera: the official camera recipe's sizes (the backbone is the encoder= choice;
# fpn and view_transform default to stage4 / lss_aspp at this preset, see conf/modality/camera.yaml).
encoder:
  frozen_stages: 0        # stem + stage 0 frozen = the official frozen_stages=1 (mmcls counts stages to freeze;
                          # ours names the last frozen stage). The official init, which this freeze assumes:
                          # pre-training from a SparK self-supervised ImageNet-1k ConvNeXt-S, the scratch detector
                          # from a supervised ImageNet-1k ConvNeXt-S: encoder.init=file encoder.weights=PATH (or
                          # init=stage with an in-project 2D stage's export). A random frozen stem is refused.
fpn:
  out_channels: 256       # 768 -> 256 (official)
