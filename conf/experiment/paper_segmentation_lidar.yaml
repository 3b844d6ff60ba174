# @package _global_
# segmentation_lidar with the paper-preset schedule: lr 2e-3, one-cycle to 2e-3.
defaults:
  - segmentation_lidar                              # the recipe; below: where the paper's differs
  - override /task: segmentation
  - override /modality: lidar
  - override /preset: paper
  - _self_

recipe: {name: segmentation_lidar, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-3
scheduler:
  max_lr: 2.0e-3
