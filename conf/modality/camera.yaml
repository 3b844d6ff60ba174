# @package _global_
# Camera pre-training: 6 masked views -> ConvNeXt + FPN -> view transform -> volume; RGB + depth loss.
# For a quick CPU run pick a small backbone: modality=camera encoder=convnext_nano.
defaults:
  - /fpn: stage2             # one stride-8 output for the LSS lift (experiment=paper_*: stage4, official)
  - /view_transform: lss_aspp   # the paper's LSS lift (experiment=paper_*: lss_aspp_official)
  - override /encoder: convnext_s
  - override /mask: image_patches
  - override /rays: depth_aware_rgb
  - override /scheduler: warmup_cosine

neck:
  in_channels: ${view_transform.out_channels}
# the modality's encoder branches; every task builds its model from them (masks are null when fine-tuning)
branches:
  camera:
    _target_: unipad.encoders.camera_branch.CameraBranch
    grid: ${grid}
    backbone: ${encoder}
    fpn: ${fpn}
    view_transform: ${view_transform}
    mask: ${mask}
    grid_mask: null          # GridMask on the normalised images in training (the camera detection recipes set it)
