# @package _global_
# benchmarks/pretrain_gain.py --preset gpu: what every job of the preset shares.
# Paper-sized volume and ConvNeXt-S on one GPU, the official schedules.
# data: the synthetic world exported as nuScenes (mini split names), identical for every job of the preset.
defaults:
  - override /preset: paper
  - override /data: synthetic_nuscenes
  - override /logger: none
  - _self_

data:
  train_scenes: 8
  val_scenes: 2
  frames_per_scene: 20
validate_before_fit: false
