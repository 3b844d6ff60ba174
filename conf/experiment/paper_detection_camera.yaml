# @package _global_
# detection_camera with the official schedule at preset=paper: the UVTR query head, lr 2e-4 (backbone 0.1 x), 500 warm-up steps, cosine.
defaults:
  - detection_camera
  - override /augment_lidar: none               # the official camera fine-tune has no global 3D augmentation
  - override /preset: paper
  - override /head: uvtr
  - _self_

neck:
  out_channels: 256      # the official head reads a volume of its own width (256); no 32-channel projection
recipe: {name: detection_camera, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-4
