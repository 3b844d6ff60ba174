# @package _global_
# benchmarks/pretrain_gain.py --preset default: camera pre-training (no labels),
# experiment=pretrain_camera at the preset's sizes.
defaults:
  - /experiment/gain/default/common
  - /experiment/pretrain_camera
  - override /encoder: convnext_nano
  - _self_

trainer:
  max_epochs: 6
