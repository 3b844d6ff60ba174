# @package _global_
# The recipe of task=pretrain modality=lidar: every value of it (`python train.py task=pretrain modality=lidar`
# composes it by default). No defaults list: a file chosen by the task and modality may not override groups.
# task=pretrain, modality=lidar: depth loss only (the paper's LiDAR recipe).
# Learning rates: the short schedule of preset=cpu (few steps: 10x the official rates; peak 4e-3 = the measured
# best of 2e-3 / 4e-3 / 8e-3 at 160 steps, docs/benchmarks.md).
# Official: lr 2e-5, one-cycle to 2e-4 = experiment=paper_pretrain_lidar.
recipe: {name: pretrain_lidar, schedule: short}   # what ran: checked at start (unipad/app/config_checks.py)
task:
  loss_weights:
    depth: 10.0
    rgb: 0.0
  optimizer:
    lr: 2.0e-4
scheduler:
  max_lr: 4.0e-3
