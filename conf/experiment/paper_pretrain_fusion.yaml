# @package _global_
# pretrain_fusion with the official schedule at preset=paper: lr 2e-4 (backbone 0.1 x), 500 warm-up steps, cosine.
defaults:
  - pretrain_fusion
  - override /preset: paper
  - _self_

recipe: {name: pretrain_fusion, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-4
