# @package _global_
# task=detection, modality=lidar with its recipe, conf/recipe/detection_lidar.yaml (the short schedule of preset=cpu):
# the same run as `python train.py task=detection modality=lidar`.
# The official schedule at preset=paper: experiment=paper_detection_lidar.
defaults:
  - override /task: detection
  - override /modality: lidar
