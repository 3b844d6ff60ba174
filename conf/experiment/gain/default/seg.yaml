# @package _global_
# benchmarks/pretrain_gain.py --preset default: LiDAR segmentation fine-tune (scratch and pre-trained arms),
# experiment=segmentation_lidar at the preset's sizes; 100 steps of 2 frames at every label fraction.
defaults:
  - /experiment/gain/default/common
  - /experiment/segmentation_lidar
  - override /task: segmentation
  - override /modality: lidar
  - _self_

trainer:
  max_steps: 100
