# @package _global_
# The recipe of task=detection modality=fusion: every value of it (`python train.py task=detection modality=fusion`
# composes it by default). No defaults list: a file chosen by the task and modality may not override groups.
# task=detection, modality=fusion: unmasked branches, no render panels, the image backbone at 0.1 x the lr.
# Learning rate: the short schedule of preset=cpu (5x the official rate; the warm-up length is the preset's).
# Official: lr 2e-4 = experiment=paper_detection_fusion.
# Augmentation as the official fusion fine-tune: GridMask on the images in training, photometric distortion.
recipe: {name: detection_fusion, schedule: short}   # what ran: checked at start (unipad/app/config_checks.py)
branches:
  lidar:
    mask: null
  camera:
    mask: null
    grid_mask:                 # official: GridMask(True, True, rotate=1, offset=False, ratio=0.5, mode=1, prob=0.7)
      _target_: unipad.encoders.grid_mask.GridMask
      use_h: true
      use_w: true
      rotate: 1
      offset: false
      ratio: 0.5
      mode: 1
      prob: 0.7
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
  loss_weights:
    depth_net: 0.0             # no depth-net supervision of a view transform
  tta_flip: false              # flip test-time augmentation in evaluation (eval.py ckpt=... task.tta_flip=true)
  tta_scales: [1.0]            # point scales of the test-time variants (official test config: [1.0, 1.06, 0.96])
  lr_mult:
    branches.camera.backbone: ${unipad.init_lr_mult:${encoder.init},${pretrained},0.1}   # 0.1 x on trained weights only
# The official fine-tunes' photometric augmentation (PhotoMetricDistortionMultiViewImage), per view on the loaded
# images; it applies where data.train_transforms lists it, e.g. 'data.train_transforms=[${augment.photometric}]'
# (nuScenes-format data; docs/data.md "Camera augmentation").
augment:
  photometric:
    _target_: unipad.data.transforms.PhotoMetricDistortion
    brightness_delta: 32
    contrast_range: [0.5, 1.5]
    saturation_range: [0.5, 1.5]
    hue_delta: 18
