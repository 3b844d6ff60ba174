# @package _global_
# task=detection, modality=fusion: unmasked branches, no render panels; fusion: lr 2e-4, image backbone at 0.1 x.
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
    lr: 2.0e-4
  lr_mult:
    branches.camera.backbone: 0.1
