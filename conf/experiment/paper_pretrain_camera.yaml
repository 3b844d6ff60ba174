# @package _global_
# pretrain_camera with the official schedule at preset=paper: lr 2e-4 (backbone 0.1 x), 500 warm-up steps, cosine.
defaults:
  - pretrain_camera
  - override /augment_lidar: none               # the official camera pre-training has no augmentation besides the mask
  - override /preset: paper
  - override /renderer: neus_official   # the official render head (conf/renderer/neus_official.yaml)
  - _self_

recipe: {name: pretrain_camera, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-4
