# @package _global_
# benchmarks/pretrain_gain.py --preset default: camera detection fine-tune (scratch and pre-trained arms),
# experiment=detection_camera at the preset's sizes.
defaults:
  - /experiment/gain/default/common
  - /experiment/detection_camera
  - override /encoder: convnext_nano
  - _self_

data:
  label_fraction: 0.5
trainer:
  max_epochs: 10
  check_val_every_n_epoch: 10
