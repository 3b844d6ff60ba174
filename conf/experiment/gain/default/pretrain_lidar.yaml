# @package _global_
# benchmarks/pretrain_gain.py --preset default: LiDAR pre-training on the whole unlabelled pool,
# experiment=pretrain_lidar at the preset's sizes: 600 steps of 2 frames (3.75 passes over the 320 frames).
defaults:
  - /experiment/gain/default/common
  - /experiment/pretrain_lidar
  - override /task: pretrain
  - override /modality: lidar
  - _self_

trainer:
  max_steps: 600
