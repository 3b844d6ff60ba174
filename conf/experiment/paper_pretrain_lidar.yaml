# @package _global_
# pretrain_lidar with the official schedule at preset=paper: lr 2e-5, one-cycle to 2e-4 -> 2e-9.
defaults:
  - pretrain_lidar
  - override /preset: paper
  - _self_

recipe: {name: pretrain_lidar, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-5
scheduler:
  max_lr: 2.0e-4
