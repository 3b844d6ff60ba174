# @package _global_
# benchmarks/pretrain_gain.py --preset quick: LiDAR pre-training (no labels),
# experiment=pretrain_lidar at the preset's sizes.
defaults:
  - /experiment/gain/quick/common
  - /experiment/pretrain_lidar
  - override /task: pretrain
  - override /modality: lidar
  - _self_
