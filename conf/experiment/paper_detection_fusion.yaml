# @package _global_
# detection_fusion with the official schedule at preset=paper (final_uvtr_fusion_vs0.075_finetune.py): the UVTR query
# head; lr 4e-5 cyclic (one-cycle 4e-5 -> 4e-4 -> 4e-9, 40 % up), every pre-trained part at 0.1 x, 20 epochs; started
# as the official one is, from the merged fine-tuned camera and LiDAR detectors:
#   python -m unipad.artifacts.merge_exports CAM/finetuned.pt LIDAR/finetuned.pt --prefer last --out merged.pt
#   python train.py task=detection modality=fusion experiment=paper_detection_fusion pretrained=merged.pt pretrained_parts=all
# (camera first, the LiDAR detector's projection and head win, as the official dict union; a fusion pre-training
# export, pretrained=PATH without pretrained_parts, also works: the paper route is the merge).
defaults:
  - detection_fusion                              # the recipe; below: where the paper's differs
  - override /task: detection
  - override /modality: fusion
  - override /fpn: stage4                      # stage 4 only, one output (official)
  - override /view_transform: lss_aspp_official   # the official lift details
  - override /augment_lidar: official_finetune   # as the official fusion fine-tune
  - override /gt_paste: official_fusion          # its GT-paste with image crops (sample_2d, depth order), off in the
                                                 # last 5 epochs (data=nuscenes / synthetic_nuscenes with images)
  - override /preset: paper
  - override /head: uvtr
  - override /scheduler: one_cycle               # official lr_config policy=cyclic, target_ratio (10, 1e-4), step_ratio_up 0.4
  - _self_

neck:
  out_channels: 256      # the official head reads a volume of its own width (256); no 32-channel projection
  num_layers: 3          # the merged LiDAR detector's 3 projection convs all load (official: the 3 extra convs of
                         # pts_neck run on the LiDAR volume before the sum with the camera's; here after it)
recipe: {name: detection_fusion, schedule: official}   # the task and modality these rates are for
task:
  optimizer:
    lr: 4.0e-5
  lr_mult:                # official paramwise custom_keys at 0.1 x: img_backbone, img_neck, view_trans, input_proj,
                          # depth_net (our camera branch), pts_middle_encoder, pts_backbone, pts_neck (our LiDAR branch);
                          # the projection and the head train at 1 x. Trained weights only (a random part keeps 1 x);
                          # branches.camera.backbone: the recipe's (0.1 x).
    branches.camera.fpn: ${unipad.init_lr_mult:random,${pretrained},0.1}
    branches.camera.view_transform: ${unipad.init_lr_mult:random,${pretrained},0.1}
    branches.lidar.encoder: ${unipad.init_lr_mult:random,${pretrained},0.1}
    branches.lidar.dense: ${unipad.init_lr_mult:random,${pretrained},0.1}
scheduler:
  max_lr: 4.0e-4          # 10 x the base rate at 40 % of the steps, then down to 4e-9
trainer:
  max_epochs: 20          # official runner max_epochs=20 (its ablation fine-tune: 12)
encoder:
  frozen_stages: 0        # stem + stage 0 frozen = the official frozen_stages=1 (mmcls counts stages to freeze;
                          # ours names the last frozen stage). The official init, which this freeze assumes:
                          # pre-training from a SparK self-supervised ImageNet-1k ConvNeXt-S, the scratch detector
                          # from a supervised ImageNet-1k ConvNeXt-S: encoder.init=file encoder.weights=PATH (or
                          # init=stage with an in-project 2D stage's export). A random frozen stem is refused.
