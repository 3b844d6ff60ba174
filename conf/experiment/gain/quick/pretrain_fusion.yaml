# @package _global_
# benchmarks/pretrain_gain.py --preset quick: fusion pre-training (no labels),
# experiment=pretrain_fusion at the preset's sizes.
defaults:
  - /experiment/gain/quick/common
  - /experiment/pretrain_fusion
  - override /task: pretrain
  - override /modality: fusion
  - override /encoder: convnext_pico
  - _self_
