# @package _global_
# detection_fusion with the official schedule at preset=paper: the UVTR query head, lr 2e-4 (backbone 0.1 x), 500 warm-up steps, cosine.
defaults:
  - detection_fusion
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
