# @package _global_
# benchmarks/pretrain_gain.py --preset gpu: fusion detection fine-tune (scratch and pre-trained arms),
# experiment=paper_detection_fusion (the UVTR query head, the official fusion fine-tune schedule).
defaults:
  - /experiment/gain/gpu/common
  - /experiment/paper_detection_fusion
  - override /encoder: convnext_s
  - _self_

trainer:
  max_epochs: 12
  check_val_every_n_epoch: 12
