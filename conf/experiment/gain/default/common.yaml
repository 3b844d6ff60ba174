# @package _global_
# benchmarks/pretrain_gain.py --preset default: what every job of the preset shares.
# The 2-core CPU preset (preset=cpu sizes), the paper's regime: a large unlabelled pool, few labels.
# data: one synthetic world for every job and seed (data.seed fixed; the model seed varies), exported once as
# nuScenes v1.0-trainval (official train / val scene names, read and scored by the export's custom splits):
# 40 training scenes x 8 frames (320 frames, pre-training sees all of them without labels; fine-tunes a fixed
# nested subset, data.label_fraction) and 4 held-out scenes x 8 frames that no job trains on.
# Every job runs a step budget (trainer.max_steps, set per kind) and validates once, at its last step.
defaults:
  - override /preset: cpu
  - override /data: synthetic_nuscenes
  - override /logger: none
  - _self_

data:
  version: v1.0-trainval
  seed: 0
  train_scenes: 40
  val_scenes: 4
  frames_per_scene: 8
validate_before_fit: false
trainer:
  max_epochs: -1
  check_val_every_n_epoch: null
  val_check_interval: ${trainer.max_steps}
