# @package _global_
# The recipe of task=detection modality=lidar: every value of it (`python train.py task=detection modality=lidar`
# composes it by default). No defaults list: a file chosen by the task and modality may not override groups.
# task=detection, modality=lidar: unmasked branches, no render panels (the LiDAR recipe).
# Learning rates: the short schedule of preset=cpu (few steps: 10x the official rates).
# Official (UVTR-L fine-tune): lr 1e-4, one-cycle to 1e-3, clip 10, 20 epochs = experiment=paper_detection_lidar.
# As the official fine-tune: 3 Conv3d on the volume before the head (the 3D FPN's extra convs there).
# Augmentation: none on data=synthetic; the official fine-tune set on nuScenes-format data with
# augment_lidar=official_finetune, GT-paste with gt_paste=official, class balancing with data.cbgs=true
# (all three: experiment=paper_detection_lidar).
recipe: {name: detection_lidar, schedule: short}   # what ran: checked at start (unipad/app/config_checks.py)
branches:
  lidar:
    mask: null
callbacks:
  render_maps: null
  export:
    filename: finetuned.pt     # the fine-tuned parts (not a pre-training export)
optimized_metric: val/NDS      # devkit NDS on nuScenes-format data; synthetic data has val/center_hit_rate
neck:
  num_layers: 3
task:
  optimizer:
    lr: 2.0e-4
  loss_weights:
    depth_net: 0.0             # no depth-net supervision of a view transform
  tta_flip: false              # flip test-time augmentation in evaluation (eval.py ckpt=... task.tta_flip=true)
  tta_scales: [1.0]            # point scales of the test-time variants (official test config: [1.0, 1.06, 0.96])
scheduler:
  max_lr: 4.0e-3
