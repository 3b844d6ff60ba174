# 3D detection fine-tuning: fused unified volume -> own projection -> BEV collapse + conv neck ->
# CenterPoint-style head (6 task groups), gaussian focal + L1 losses; nuScenes devkit metrics on
# nuScenes-format data (data=nuscenes), a non-official val/center_hit_rate otherwise.
#   python train.py task=detection modality=lidar pretrained=PATH pretrained_parts=[encoder]
_target_: unipad.tasks.detection.DetectionTask
grid: ${grid}
branches: ${branches}              # the modality's branches; the recipe (conf/recipe/) sets their masks to null
projection: ${neck}                # the fine-tune's own projection (share_projection=true loads the pre-trained one)
fuser: ${oc.select:fuser,null}
bev_neck:
  _target_: unipad.heads.center_head.BEVNeck
  grid: ${grid}
  volume_channels: ${neck.out_channels}
  out_channels: 64
  num_layers: 2
head:
  _target_: unipad.heads.center_head.CenterHead
  in_channels: ${..bev_neck.out_channels}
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
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 2.0e-4
  weight_decay: 0.01
scheduler: ${scheduler}
loss_weights:
  heatmap: 1.0
  bbox: 0.25
  depth_net: 0.0       # BEVDepth-style depth supervision of the camera view transform
seed: ${seed}
lr_mult: {}
pretrained: ${pretrained}
pretrained_parts: ${pretrained_parts}
pretrained_strict: ${pretrained_strict}
share_projection: false        # true: load the pre-training projection too (shared-projection ablation)
attribute_rule: velocity       # attributes from the predicted speed; "default" = one fixed attribute per class
eval_config: detection_cvpr_2019
min_box_points: 1              # GT boxes with fewer LiDAR points are ignored (the devkit drops them)
quick_metric_distance: 2.0
quick_metric_score: 0.3
plot_every_n_epochs: 1
