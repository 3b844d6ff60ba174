# @package _global_
# benchmarks/pretrain_gain.py --preset default: LiDAR segmentation fine-tune (scratch and pre-trained arms),
# experiment=segmentation_lidar at the preset's sizes.
defaults:
  - /experiment/gain/default/common
  - /experiment/segmentation_lidar
  - _self_

data:
  label_fraction: 0.2
trainer:
  max_epochs: 30
  check_val_every_n_epoch: 30
