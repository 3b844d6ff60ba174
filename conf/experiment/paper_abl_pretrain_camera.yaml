# @package _global_
# The paper's camera ablation pipeline (Tables 3, 5, 8-16), pre-training: the official vs0.1 config
# (projects/configs/unipad/uvtr_cam_vs0.1_pretrain.py) where it differs from paper_pretrain_camera (vs0.075):
# a 128 x 128 x 5 volume of 0.8 x 0.8 x 1.6 m over [-51.2, 51.2]^2 x [-5, 3] m, the 4-level 128-channel FPN,
# the UVTR lift with the 1x1 SimpleDepth (0-64 m, 1 m bins), rays from LiDAR points up to 50 m away.
# Fine-tune on it: experiment=paper_abl_detection_camera pretrained=RUN/pretrained.pt
defaults:
  - paper_pretrain_camera                       # the paper recipe; below: where vs0.1 differs
  - override /task: pretrain
  - override /modality: camera
  - override /fpn: stages234_extra              # img_neck: FPN(start_level=1, 128, add_extra_convs=on_output, 4 outs)
  - override /view_transform: uvtr_official     # Uni3DViewTrans + depth_head=SimpleDepth, num_convs=0
  - override /augment_lidar: none               # no augmentation besides the mask (as vs0.075)
  - override /preset: paper
  - override /renderer: neus_official
  - override /rays: depth_aware_rgb_abl         # ray_sampler_cfg far_radius=50 (vs0.075: 100)
  - _self_

fpn:
  out_channels: 128          # img_neck out_channels = RenderHead in_channels (vs0.075: 256)
view_transform:
  sampling_geometry: official  # Uni3DViewTrans.coord_preparing / feat_sampling: min corners, align_corners=True
grid:                        # point_cloud_range, unified_voxel_size (unified_voxel_shape 128 x 128 x 5)
  pc_range: [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
  voxel_size: [0.8, 0.8, 1.6]
