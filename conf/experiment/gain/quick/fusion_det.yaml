# @package _global_
# benchmarks/pretrain_gain.py --preset quick: fusion detection fine-tune (scratch and pre-trained arms),
# experiment=detection_fusion at the preset's sizes.
defaults:
  - /experiment/gain/quick/common
  - /experiment/detection_fusion
  - override /task: detection
  - override /modality: fusion
  - override /encoder: convnext_pico
  - _self_
