# @package _global_
# benchmarks/pretrain_gain.py --preset quick: camera pre-training (no labels),
# experiment=pretrain_camera at the preset's sizes.
defaults:
  - /experiment/gain/quick/common
  - /experiment/pretrain_camera
  - override /task: pretrain
  - override /modality: camera
  - override /encoder: convnext_pico
  - _self_
