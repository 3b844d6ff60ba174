# @package _global_
# task=segmentation, modality=lidar with its recipe, conf/recipe/segmentation_lidar.yaml
# (the short schedule of preset=cpu):
# the same run as `python train.py task=segmentation modality=lidar`.
# The paper-preset schedule: experiment=paper_segmentation_lidar.
defaults:
  - override /task: segmentation
  - override /modality: lidar
