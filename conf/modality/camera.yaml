# @package _global_
# Camera pre-training: 6 masked views -> ConvNeXt + FPN -> view transform -> volume; RGB + depth loss.
# For a quick CPU run pick a small backbone: modality=camera encoder=convnext_nano.
defaults:
  - /fpn: default
  - /view_transform: uvtr
  - override /encoder: convnext_s
  - override /mask: image_patches
  - override /sampler: depth_aware
  - override /scheduler: warmup_cosine

sampler:
  fill_pixels: true      # views with few LiDAR points are topped up with colour-only rays
neck:
  in_channels: ${view_transform.out_channels}
task:
  branches:
    camera:
      _target_: unipad.encoders.camera_branch.CameraBranch
      grid: ${grid}
      backbone: ${encoder}
      fpn: ${fpn}
      view_transform: ${view_transform}
      mask: ${mask}
  loss_weights:
    depth: 10.0
    rgb: 10.0
  optimizer:
    lr: 2.0e-4
  lr_mult:
    branches.camera.backbone: 0.1   # official: image backbone at 0.1 x lr
