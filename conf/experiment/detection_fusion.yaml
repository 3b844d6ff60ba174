# @package _global_
# task=detection, modality=fusion with its recipe, conf/recipe/detection_fusion.yaml (the short schedule of preset=cpu):
# the same run as `python train.py task=detection modality=fusion`.
# The official schedule at preset=paper: experiment=paper_detection_fusion.
defaults:
  - override /task: detection
  - override /modality: fusion
