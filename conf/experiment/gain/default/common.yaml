# @package _global_
# benchmarks/pretrain_gain.py --preset default: what every job of the preset shares.
# The 2-core CPU preset, sized for about 90 minutes with 3 seeds.
# data: the synthetic world exported as nuScenes (mini split names), identical for every job of the preset.
defaults:
  - override /preset: cpu
  - override /data: synthetic_nuscenes
  - override /logger: none
  - _self_

data:
  train_scenes: 6
  val_scenes: 2
  frames_per_scene: 6
validate_before_fit: false
