# @package _global_
# detection_lidar with the official schedule at preset=paper: lr 2e-5, one-cycle to 2e-4.
defaults:
  - detection_lidar
  - override /preset: paper
  - _self_

recipe: {name: detection_lidar, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-5
scheduler:
  max_lr: 2.0e-4
