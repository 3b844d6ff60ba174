# @package _global_
# task=detection, modality=camera with its recipe, conf/recipe/detection_camera.yaml (the short schedule of preset=cpu):
# the same run as `python train.py task=detection modality=camera`.
# The official schedule at preset=paper: experiment=paper_detection_camera.
defaults:
  - override /task: detection
  - override /modality: camera
