# @package _global_
# pretrain_camera with the official schedule at preset=paper: lr 2e-4 (backbone 0.1 x), 500 warm-up steps, cosine.
defaults:
  - pretrain_camera                              # the recipe; below: where the paper's differs
  - override /task: pretrain
  - override /modality: camera
  - override /fpn: stage4                      # stage 4 only, one output (official)
  - override /view_transform: lss_aspp_official   # the official lift details
  - override /augment_lidar: none               # the official camera pre-training has no augmentation besides the mask
  - override /preset: paper
  - override /renderer: neus_official   # the official render head (conf/renderer/neus_official.yaml)
  - _self_

recipe: {name: pretrain_camera, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-4
encoder:
  frozen_stages: 0        # stem + stage 0 frozen = the official frozen_stages=1 (mmcls counts stages to freeze;
                          # ours names the last frozen stage). The official init, which this freeze assumes:
                          # pre-training from a SparK self-supervised ImageNet-1k ConvNeXt-S, the scratch detector
                          # from a supervised ImageNet-1k ConvNeXt-S: encoder.init=file encoder.weights=PATH (or
                          # init=stage with an in-project 2D stage's export). A random frozen stem is refused.
