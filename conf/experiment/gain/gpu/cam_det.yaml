# @package _global_
# benchmarks/pretrain_gain.py --preset gpu: camera detection fine-tune (scratch and pre-trained arms),
# experiment=paper_detection_camera at the preset's sizes.
defaults:
  - /experiment/gain/gpu/common
  - /experiment/paper_detection_camera
  - override /encoder: convnext_s
  - _self_

trainer:
  max_epochs: 12
  check_val_every_n_epoch: 12
