# @package _global_
# benchmarks/pretrain_gain.py --preset default: LiDAR pre-training (no labels),
# experiment=pretrain_lidar at the preset's sizes.
defaults:
  - /experiment/gain/default/common
  - /experiment/pretrain_lidar
  - _self_

trainer:
  max_epochs: 12
