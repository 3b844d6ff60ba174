# @package _global_
# task=detection, modality=lidar: unmasked branches, no render panels (the LiDAR recipe).
# Learning rates: the short schedule of preset=cpu (few steps: 10x the official rates).
# Official: lr 2e-5, one-cycle to 2e-4 = experiment=paper_detection_lidar.
recipe: {name: detection_lidar, schedule: short}   # what ran: checked at start (unipad/config_checks.py)
branches:
  lidar:
    mask: null
callbacks:
  render_maps: null
  export:
    filename: finetuned.pt     # the fine-tuned parts (not a pre-training export)
optimized_metric: val/NDS      # devkit NDS on nuScenes-format data; synthetic data has val/center_hit_rate
task:
  optimizer:
    lr: 2.0e-4
scheduler:
  max_lr: 4.0e-3
