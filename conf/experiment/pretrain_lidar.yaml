# @package _global_
# task=pretrain, modality=lidar with its recipe, conf/recipe/pretrain_lidar.yaml (the short schedule of preset=cpu):
# the same run as `python train.py task=pretrain modality=lidar`.
# The official schedule at preset=paper: experiment=paper_pretrain_lidar.
defaults:
  - override /task: pretrain
  - override /modality: lidar
