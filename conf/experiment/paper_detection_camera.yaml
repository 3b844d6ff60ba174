# @package _global_
# detection_camera with the official schedule at preset=paper: lr 2e-4 (backbone 0.1 x), 500 warm-up steps, cosine.
defaults:
  - detection_camera
  - override /preset: paper
  - _self_

recipe: {name: detection_camera, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 2.0e-4
