# @package _global_
# benchmarks/pretrain_gain.py --preset default: fusion pre-training (LiDAR + ConvNeXt-nano cameras) on the whole
# unlabelled pool, for the optional fusion study (--only fusion_det; not in the default's studies: CPU budget).
defaults:
  - /experiment/gain/default/common
  - /experiment/pretrain_fusion
  - override /task: pretrain
  - override /modality: fusion
  - override /encoder: convnext_nano
  - _self_

trainer:
  max_steps: 600
