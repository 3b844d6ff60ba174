# @package _global_
# The paper's camera ablation pipeline (Tables 3, 5, 8-16), fine-tune: the official
# projects/configs/unipad_abl/abl_uvtr_cam_vs0.1_finetune.py where it differs from paper_detection_camera
# (vs0.075): the vs0.1 volume, neck and lift of paper_abl_pretrain_camera, the UVTR head without denoising
# (UVTRHead, 128 wide, no IoU branch), 12 epochs on 50 % of the training frames (load_interval=2), the
# pre-training's global rotation / scale on top of GridMask + photometric distortion, no depth-net loss.
#   python train.py experiment=paper_abl_detection_camera pretrained=RUN/pretrained.pt data=nuscenes ...
defaults:
  - paper_detection_camera                      # the paper recipe; below: where vs0.1 differs
  - override /task: detection
  - override /modality: camera
  - override /fpn: stages234_extra              # img_neck: FPN(start_level=1, 128, add_extra_convs=on_output, 4 outs)
  - override /view_transform: uvtr_official     # Uni3DViewTrans (num_convs=3, 128) + depth_head=SimpleDepth
  - override /augment_lidar: official_pretrain  # UnifiedRotScaleTransFlip(rot +-0.3925, scale 0.95..1.05), no flips
  - override /preset: paper
  - override /head: uvtr
  - _self_

grid:                        # point_cloud_range, unified_voxel_size (unified_voxel_shape 128 x 128 x 5)
  pc_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
  voxel_size: [0.8, 0.8, 1.6]
fpn:
  out_channels: 128          # img_neck out_channels = view_cfg embed_dim = head in_channels
view_transform:
  sampling_geometry: official  # Uni3DViewTrans.coord_preparing / feat_sampling: min corners, align_corners=True
neck:
  out_channels: 128          # the head reads a 128-channel volume
data:
  label_fraction: 0.5        # load_interval=2: half the training frames (ours: a seeded nested subset)
task:
  loss_weights:
    depth_net: 0.0           # Uni3DViewTrans has no depth loss (the vs0.075 LSS lift's is 1.0)
head:                        # UVTRHead + Uni3DDETR (no denoising), NMSFreeCoder
  embed_dims: 128            # MultiheadAttention / UniCrossAtten / FFN embed_dims
  dn_groups: 0               # UVTRHead: no denoising queries (UVTRDNHead: 10)
  loss_weights: {iou: 0.0}   # GIoULoss loss_weight=0: no IoU branch (FocalLoss 2 and L1Loss 0.25 as UVTRDNHead)
  code_weights: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  iou_score_power: 0.0       # NMSFreeCoder: the class score alone
