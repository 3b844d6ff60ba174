# @package _global_
# benchmarks/pretrain_gain.py --preset quick: what every job of the preset shares.
# A few minutes; smoke test of the default preset's protocol at tiny sizes (numbers meaningless): one world for
# every job (data.seed fixed), exported as nuScenes v1.0-trainval and read / scored by its custom splits;
# 2 steps per job, one validation at the last step.
defaults:
  - override /preset: test
  - override /data: synthetic_nuscenes
  - override /logger: none
  - _self_

data:
  version: v1.0-trainval
  seed: 0
  train_scenes: 2
  val_scenes: 2
  frames_per_scene: 2
validate_before_fit: false
trainer:
  max_epochs: -1
  max_steps: 2
  check_val_every_n_epoch: null
  val_check_interval: ${trainer.max_steps}
