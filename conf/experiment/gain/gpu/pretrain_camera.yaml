# @package _global_
# benchmarks/pretrain_gain.py --preset gpu: camera pre-training (no labels),
# experiment=paper_pretrain_camera at the preset's sizes.
defaults:
  - /experiment/gain/gpu/common
  - /experiment/paper_pretrain_camera
  - override /encoder: convnext_s
  - _self_

trainer:
  max_epochs: 12
