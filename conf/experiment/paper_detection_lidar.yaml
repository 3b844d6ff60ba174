# @package _global_
# detection_lidar with the official UVTR-L fine-tune at preset=paper: the UVTR query head, lr 1e-4, one-cycle
# to 1e-3 -> 1e-8 (mmcv cyclic, target ratios 10 and 1e-4, 40 % up), gradient clip 10, 20 epochs.
defaults:
  - detection_lidar                              # the recipe; below: where the paper's differs
  - override /task: detection
  - override /modality: lidar
  - override /augment_lidar: official_finetune   # rot +-0.785, scale 0.9..1.1, shift std 0.5 m, flips (data=nuscenes)
  - override /gt_paste: official_final           # GT-paste of final_uvtr_lidar_vs0.075_finetune.py, off in the last 5
                                                 # epochs ("comment this for the last 5 epoch"; data=nuscenes)
  - override /preset: paper
  - override /head: uvtr
  - _self_

neck:
  out_channels: 256      # the official head reads a volume of its own width (256); no 32-channel projection
recipe: {name: detection_lidar, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 1.0e-4
scheduler:
  max_lr: 1.0e-3
data:
  cbgs: true             # CBGSDataset around the train set (final_uvtr_lidar_vs0.075_finetune.py)
trainer:
  gradient_clip_val: 10.0
  max_epochs: 20
