# 3D detection fine-tuning: fused unified volume -> own projection -> the detection head (head=center:
# BEV collapse + CenterPoint-style head; head=uvtr: the paper's UVTR query head on the volume);
# nuScenes devkit metrics on nuScenes-format data (data=nuscenes), a non-official val/center_hit_rate otherwise.
#   python train.py task=detection modality=lidar pretrained=PATH pretrained_parts=[encoder]
_target_: unipad.tasks.detection.DetectionTask
grid: ${grid}
branches: ${branches}              # the modality's branches; the recipe (conf/recipe/) sets their masks to null
projection: ${neck}                # the fine-tune's own projection (share_projection=true loads the pre-trained one)
fuser: ${oc.select:fuser,null}
head: ${head}                      # the detection head (head group: center | uvtr)
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 2.0e-4
  weight_decay: 0.01
scheduler: ${scheduler}
loss_weights:          # the head's own terms are weighted in the head group (head.loss_weights)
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
