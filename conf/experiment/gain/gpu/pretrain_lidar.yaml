# @package _global_
# benchmarks/pretrain_gain.py --preset gpu: LiDAR pre-training (no labels),
# experiment=paper_pretrain_lidar at the preset's sizes.
defaults:
  - /experiment/gain/gpu/common
  - /experiment/paper_pretrain_lidar
  - _self_

trainer:
  max_epochs: 12
