# @package _global_
# benchmarks/pretrain_gain.py --preset default: camera detection (ConvNeXt-nano) fine-tune (scratch and
# pre-trained arms), experiment=detection_camera at the preset's sizes; 100 steps of 2 frames at every label fraction.
# The center head with all 10 classes in one task group (CenterPoint groups them in 6): one set of 6 sub-heads
# instead of 36, the head's cost / 6 (its grouped sub-heads were most of a 2-core LiDAR step).
defaults:
  - /experiment/gain/default/common
  - /experiment/detection_camera
  - override /task: detection
  - override /modality: camera
  - override /encoder: convnext_nano
  - _self_

head:
  tasks: [[car, truck, construction_vehicle, bus, trailer, barrier, motorcycle, bicycle, pedestrian, traffic_cone]]
trainer:
  max_steps: 100
