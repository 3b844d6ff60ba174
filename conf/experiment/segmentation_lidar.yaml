# @package _global_
# The recipe of task=segmentation modality=lidar: every value of it (`python train.py task=segmentation modality=lidar`
# composes it by default). No defaults list: a file chosen by the task and modality may not override groups.
# task=segmentation, modality=lidar: fine-tune the whole cloud (no mask), AdamW + one-cycle.
# Learning rates: the short schedule of preset=cpu (lr 2e-4, one-cycle to 4e-3, as measured in docs/benchmarks.md).
# The paper-preset schedule: lr 2e-3, one-cycle to 2e-3 = experiment=paper_segmentation_lidar.
recipe: {name: segmentation_lidar, schedule: short}   # what ran: checked at start (unipad/app/config_checks.py)
branches:
  lidar:
    mask: null
data:
  point_range: null              # the devkit's LidarSegEval needs one prediction per keyframe point (the U-Net clamps)
task:
  optimizer:
    lr: 2.0e-4
scheduler:
  max_lr: 4.0e-3
  pct_start: 0.1
  div_factor: 10.0
  final_div_factor: 100.0
callbacks:
  render_maps: null              # nothing is rendered when fine-tuning
  export:
    filename: finetuned.pt       # fine-tuned lidar_encoder + seg_decoder + seg_head
optimized_metric: val/miou
