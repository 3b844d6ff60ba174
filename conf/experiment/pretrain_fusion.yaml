# @package _global_
# task=pretrain, modality=fusion with its recipe, conf/recipe/pretrain_fusion.yaml (the short schedule of preset=cpu):
# the same run as `python train.py task=pretrain modality=fusion`.
# The official schedule at preset=paper: experiment=paper_pretrain_fusion.
defaults:
  - override /task: pretrain
  - override /modality: fusion
