# @package _global_
# task=pretrain, modality=camera with its recipe, conf/recipe/pretrain_camera.yaml (the short schedule of preset=cpu):
# the same run as `python train.py task=pretrain modality=camera`.
# The official schedule at preset=paper: experiment=paper_pretrain_camera.
defaults:
  - override /task: pretrain
  - override /modality: camera
