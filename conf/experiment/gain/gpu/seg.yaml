# @package _global_
# benchmarks/pretrain_gain.py --preset gpu: LiDAR segmentation fine-tune (scratch and pre-trained arms),
# experiment=paper_segmentation_lidar at the preset's sizes.
defaults:
  - /experiment/gain/gpu/common
  - /experiment/paper_segmentation_lidar
  - _self_

trainer:
  max_epochs: 20
  check_val_every_n_epoch: 20
