# @package _global_
# benchmarks/pretrain_gain.py --preset quick: LiDAR segmentation fine-tune (scratch and pre-trained arms),
# experiment=segmentation_lidar at the preset's sizes.
defaults:
  - /experiment/gain/quick/common
  - /experiment/segmentation_lidar
  - override /task: segmentation
  - override /modality: lidar
  - _self_
