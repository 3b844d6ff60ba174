# @package _global_
# task=detection, modality=camera: unmasked branches, no render panels, the image backbone at 0.1 x the lr
# (the camera recipe). As the official camera fine-tune: 3 Conv3d after the view transform (new at fine-tuning)
# and the BEVDepth-style depth-net loss at weight 1 (needs a view transform that predicts depth: with
# view_transform=bevformer pass task.loss_weights.depth_net=0).
# Learning rate: the short schedule of preset=cpu (5x the official rate; the warm-up length is the preset's).
# Official: lr 2e-4 = experiment=paper_detection_camera.
recipe: {name: detection_camera, schedule: short}   # what ran: checked at start (unipad/config_checks.py)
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
    lr: 1.0e-3
  lr_mult:
    branches.camera.backbone: 0.1
  loss_weights:
    depth_net: 1.0
