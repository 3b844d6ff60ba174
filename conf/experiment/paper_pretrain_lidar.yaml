# @package _global_
# pretrain_lidar with the official schedule at preset=paper: lr 2e-5, one-cycle to 2e-4 -> 2e-9.
defaults:
  - pretrain_lidar                              # the recipe; below: where the paper's differs
  - override /task: pretrain
  - override /modality: lidar
  - override /augment_lidar: official_pretrain   # rotation and scale, no flips (uvtr_lidar_vs0.075_pretrain.py)
  - override /preset: paper
  - override /renderer: neus_official   # the official render head (conf/renderer/neus_official.yaml)
  - _self_

recipe: {name: pretrain_lidar, schedule: official}   # the task and modality these rates are for
# effective batch 16 = 4 per GPU x 4 GPUs at the same lr (uvtr_lidar_vs0.075_pretrain.py samples_per_gpu=4,
# extra_tools/dist_train_ssl.sh): data.batch_size x trainer.devices x trainer.accumulate_grad_batches; one device
# accumulates 4 batches; on 4 GPUs: trainer=ddp trainer.devices=4 trainer.accumulate_grad_batches=1
trainer: {accumulate_grad_batches: 4}
callbacks: {effective_batch: {expected: 16}}
task:
  optimizer:
    lr: 2.0e-5
scheduler:
  max_lr: 2.0e-4
