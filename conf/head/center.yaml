# CenterPoint-style head on the BEV collapse of the fine-tune volume: heatmaps per task group + box codes,
# gaussian focal + L1 losses, circle NMS (unipad/heads/center_head.py). The CPU default.
#   python train.py task=detection head=center
_target_: unipad.heads.center_head.CenterHead
in_channels: ${.bev_neck.out_channels}
coder:
  _target_: unipad.boxes.coder.CenterBoxCoder
  grid: ${grid}
  out_size_factor: 1
assigner:
  _target_: unipad.boxes.targets.CenterTargetAssigner
  coder: ${..coder}
  num_classes: 10
  min_overlap: 0.1     # CenterPoint's gaussian radius parameters
  min_radius: 2
  max_objects: 500
tasks:
  - [car]
  - [truck, construction_vehicle]
  - [bus, trailer]
  - [barrier]
  - [motorcycle, bicycle]
  - [pedestrian, traffic_cone]
shared_channels: 64
head_channels: 64
head_layers: 2
init_bias: -2.19
code_weights: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2]   # dx dy z log-lwh sin cos vx vy
focal_alpha: 2.0
focal_beta: 4.0
loss_weights: {heatmap: 1.0, bbox: 0.25}   # CenterPoint
# circle NMS with per-class centre distances in metres (the square roots of CenterPoint's values);
# BEV rotated-IoU NMS instead: {_target_: unipad.boxes.nms.RotatedNMS, iou_threshold: 0.2}
nms:
  _target_: unipad.boxes.nms.CircleNMS
  radius: {car: 2.0, truck: 3.46, construction_vehicle: 3.46, bus: 3.16, trailer: 3.16, barrier: 1.0,
           motorcycle: 0.92, bicycle: 0.92, pedestrian: 0.42, traffic_cone: 0.42}
  pre_max: 1000
top_k: 500
score_threshold: 0.1
max_boxes: 500             # devkit limit per sample
peak_kernel: 0             # 3 = CenterNet max-pool peak extraction before top-K
post_center_range: null
bev_neck:                  # volume -> BEV map (height folded into channels, 2D convs)
  _target_: unipad.heads.center_head.BEVNeck
  grid: ${grid}
  volume_channels: ${neck.out_channels}
  out_channels: 64
  num_layers: 2
