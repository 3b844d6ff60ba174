# @package _global_
# benchmarks/pretrain_gain.py --preset quick: LiDAR detection fine-tune (scratch and pre-trained arms),
# experiment=detection_lidar at the preset's sizes.
defaults:
  - /experiment/gain/quick/common
  - /experiment/detection_lidar
  - override /task: detection
  - override /modality: lidar
  - _self_
