# 3D detection fine-tuning: fused unified volume -> own projection -> the detection head (head=center:
# BEV collapse + CenterPoint-style head; head=uvtr: the paper's UVTR query head on the volume);
# nuScenes devkit metrics on nuScenes-format data (data=nuscenes), a non-official val/center_hit_rate otherwise.
#   python train.py task=detection modality=lidar pretrained=PATH pretrained_parts=[encoder]
_target_: unipad.tasks.detection.DetectionTask
grid: ${grid}
branches: ${branches}              # the modality's branches; the recipe (conf/experiment/) sets their masks to null
projection: ${neck}                # the fine-tune's own projection (share_projection=true loads the pre-trained one)
fuser: ${oc.select:fuser,null}
head: ${head}                      # the detection head (head group: center | uvtr)
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: ???            # the experiment's (conf/experiment/<task>_<modality>.yaml)
  weight_decay: 0.01
scheduler: ${scheduler}
loss_weights:          # the head's own terms are weighted in the head group (head.loss_weights)
  depth_net: ???       # the experiment's; BEVDepth-style depth supervision of the camera view transform
seed: ${seed}
lr_mult: {}
pretrained: ${pretrained}
pretrained_parts: ${pretrained_parts}
pretrained_strict: ${pretrained_strict}
share_projection: false        # true: load the pre-training projection too (shared-projection ablation)
min_box_points: 1              # GT boxes with fewer LiDAR points are ignored (the devkit drops them)
evaluator:                     # scores validation: devkit NDS / mAP on nuScenes-format data, a quick metric always
  _target_: unipad.eval.detection_evaluator.DetectionEvaluator
  eval_config: detection_cvpr_2019
  class_range: official        # official: the config's class ranges (car 50 m, pedestrian 40 m, ...); grid: each
                               # clipped to the grid's inscribed radius (preset=cpu: 32 m; objects outside the volume
                               # are not counted; the paper grid's 54 m changes nothing)
  attribute_rule: velocity     # attributes from the predicted speed; "default" = one fixed attribute per class
  quick_metric_distance: 2.0   # val/center_hit_rate: a prediction within this many metres of a GT centre
  quick_metric_score: 0.3      # ... above this score
pictures:                      # callbacks run with the task (eval.py too): <run>/detection/bev_*.png, TensorBoard
  bev:
    _target_: unipad.callbacks.pictures.DetectionPicture
    every_n_epochs: 1          # 0 = never (the last epoch always draws)
    score_threshold: ${task.evaluator.quick_metric_score}
