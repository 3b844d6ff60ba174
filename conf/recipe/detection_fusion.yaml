# @package _global_
# task=detection, modality=fusion: unmasked branches, no render panels, the image backbone at 0.1 x the lr.
# Learning rate: the short schedule of preset=cpu (5x the official rate; the warm-up length is the preset's).
# Official: lr 2e-4 = experiment=paper_detection_fusion.
recipe: {name: detection_fusion, schedule: short}   # what ran: checked at start (unipad/config_checks.py)
branches:
  lidar:
    mask: null
  camera:
    mask: null
view_transform:
  num_convs: 3                 # 3 Conv3d after the camera view transform, new at fine-tuning (official)
callbacks:
  render_maps: null
  export:
    filename: finetuned.pt     # the fine-tuned parts (not a pre-training export)
optimized_metric: val/NDS      # devkit NDS on nuScenes-format data; synthetic data has val/center_hit_rate
task:
  optimizer:
    lr: 1.0e-3
  lr_mult:
    branches.camera.backbone: 0.1
