# @package _global_
# benchmarks/pretrain_gain.py --preset gpu: fusion pre-training (LiDAR + ConvNeXt-S cameras, no labels),
# experiment=paper_pretrain_fusion.
defaults:
  - /experiment/gain/gpu/common
  - /experiment/paper_pretrain_fusion
  - override /encoder: convnext_s
  - _self_

trainer:
  max_epochs: 12
