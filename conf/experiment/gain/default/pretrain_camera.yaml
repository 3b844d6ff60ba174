# @package _global_
# benchmarks/pretrain_gain.py --preset default: camera pre-training (ConvNeXt-nano) on the whole unlabelled pool,
# experiment=pretrain_camera at the preset's sizes: 600 steps of 2 frames.
defaults:
  - /experiment/gain/default/common
  - /experiment/pretrain_camera
  - override /task: pretrain
  - override /modality: camera
  - override /encoder: convnext_nano
  - _self_

trainer:
  max_steps: 600
