# @package _global_
# task=segmentation, modality=lidar: fine-tune the whole cloud (no mask), AdamW + one-cycle to 2e-3.
branches:
  lidar:
    mask: null
data:
  point_range: null              # the devkit's LidarSegEval needs one prediction per keyframe point (the U-Net clamps)
scheduler:
  max_lr: 2.0e-3
  pct_start: 0.1
  div_factor: 10.0
  final_div_factor: 100.0
callbacks:
  render_maps: null              # nothing is rendered when fine-tuning
  export:
    filename: finetuned.pt       # fine-tuned lidar_encoder + seg_decoder + seg_head
optimized_metric: val/miou
