# @package _global_
# benchmarks/pretrain_gain.py --preset quick: camera detection fine-tune (scratch and pre-trained arms),
# experiment=detection_camera at the preset's sizes.
defaults:
  - /experiment/gain/quick/common
  - /experiment/detection_camera
  - override /task: detection
  - override /modality: camera
  - override /encoder: convnext_pico
  - _self_
