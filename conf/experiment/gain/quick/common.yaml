# @package _global_
# benchmarks/pretrain_gain.py --preset quick: what every job of the preset shares.
# A few minutes; smoke test: tiny sizes, a handful of steps, numbers meaningless.
# data: the synthetic world exported as nuScenes (mini split names), identical for every job of the preset.
defaults:
  - override /preset: test
  - override /data: synthetic_nuscenes
  - override /logger: none
  - _self_

data:
  train_scenes: 1
  val_scenes: 2
  frames_per_scene: 2
validate_before_fit: false
trainer:
  max_epochs: 1
