# @package _global_
# detection_fusion with the official schedule at preset=paper: the UVTR query head, lr 2e-4 (backbone 0.1 x), 500 warm-up steps, cosine.
defaults:
  - detection_fusion                              # the recipe; below: where the paper's differs
  - override /task: detection
  - override /modality: fusion
  - override /fpn: stage4                      # stage 4 only, one output (official)
  - override /view_transform: lss_aspp_official   # the official lift details
  - override /augment_lidar: official_finetune   # as the official fusion fine-tune (its image-crop GT-paste: not available)
  - override /preset: paper
  - override /head: uvtr
  - _self_

neck:
  out_channels: 256      # the official head reads a volume of its own width (256); no 32-channel projection
recipe: {name: detection_fusion, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-4
encoder:
  frozen_stages: 0        # stem + stage 0 frozen = the official frozen_stages=1 (mmcls counts stages to freeze;
                          # ours names the last frozen stage). The official init, which this freeze assumes:
                          # pre-training from a SparK self-supervised ImageNet-1k ConvNeXt-S, the scratch detector
                          # from a supervised ImageNet-1k ConvNeXt-S: encoder.init=file encoder.weights=PATH (or
                          # init=stage with an in-project 2D stage's export). A random frozen stem is refused.
