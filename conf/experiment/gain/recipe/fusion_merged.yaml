# @package _global_
# benchmarks/gain_v2.py's fusion_merged kind: what the official fusion fine-tune (final_uvtr_fusion_vs0.075_finetune.py,
# experiment=paper_detection_fusion) changes in a preset's fusion_det recipe, at the study's short step budgets. Read
# by conf/experiment/gain/<preset>/fusion_merged.yaml after that preset's fusion_det file. The start: a merge of a
# fine-tuned camera and a fine-tuned LiDAR detector (pretrained=merged.pt pretrained_parts=all, set by the runner).
defaults:
  - /experiment/gain/recipe/no_scheduler   # scheduler: null, so the one below does not inherit the preset's warm-up
  - _self_

# The learning-rate structure of the official fusion fine-tune: one-cycle to 10 x the base rate at 40 % of the steps
# (official lr_config policy=cyclic, target_ratio (10, 1e-4), step_ratio_up 0.4), every pre-trained part at 0.1 x,
# the projection and the head at 1 x. Its peak is 0.4 x the official LiDAR fine-tune's (4e-4 against 1e-3); here
# 0.4 x the short LiDAR recipe's (experiment=detection_lidar: max_lr 4e-3), the rate of the study's LiDAR detectors:
# 1.6e-4 -> 1.6e-3 -> 1.6e-8.
scheduler:                # conf/scheduler/one_cycle.yaml at this peak
  _target_: unipad.tasks.schedules.one_cycle
  _partial_: true
  max_lr: 1.6e-3
  pct_start: 0.4
  div_factor: 10.0
  final_div_factor: 1.0e4
task:
  optimizer:
    lr: 1.6e-4
  lr_mult:                # as experiment=paper_detection_fusion; branches.camera.backbone: the recipe's (0.1 x)
    branches.camera.fpn: ${unipad.init_lr_mult:random,${pretrained},0.1}
    branches.camera.view_transform: ${unipad.init_lr_mult:random,${pretrained},0.1}
    branches.lidar.encoder: ${unipad.init_lr_mult:random,${pretrained},0.1}
    branches.lidar.dense: ${unipad.init_lr_mult:random,${pretrained},0.1}
# The LiDAR detector's 3 projection convs (experiment=detection_lidar: neck.num_layers 3, the official 3D FPN's extra
# convs) load whole: the merged projection is the LiDAR detector's. (The official model runs them on the LiDAR volume
# before the sum; here they run on the summed volume. With the fusion recipe's 1 layer, 2 of the 3 would be dropped.)
neck:
  num_layers: 3
