# @package _global_
# task=detection, modality=camera: unmasked branches, no render panels; camera: lr 2e-4, image backbone at 0.1 x (the camera recipe).
# As the official camera fine-tune: 3 Conv3d after the view transform (new at fine-tuning) and the BEVDepth-style
# depth-net loss at weight 1 (needs a view transform that predicts depth: with view_transform=bevformer pass
# task.loss_weights.depth_net=0).
branches:
  camera:
    mask: null
view_transform:
  num_convs: 3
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
  loss_weights:
    depth_net: 1.0
