# @package _global_
# benchmarks/pretrain_gain.py --preset gpu: what every job of the preset shares.
# Paper-sized volume, ConvNeXt-S and the official schedules (epochs) on one GPU; the detectors are the paper's
# (experiment=paper_detection_*: head=uvtr). data: one world for every job and seed (data.seed fixed), exported
# once as nuScenes v1.0-trainval at 1600 x 900 (official train / val scene names, read and scored by the
# export's custom splits): 60 training scenes x 10 frames unlabelled for pre-training, 6 held-out scenes x 10.
defaults:
  - override /preset: paper
  - override /data: synthetic_nuscenes
  - override /logger: none
  - _self_

data:
  version: v1.0-trainval
  seed: 0
  train_scenes: 60
  val_scenes: 6
  frames_per_scene: 10
validate_before_fit: false
