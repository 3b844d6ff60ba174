# @package _global_
# Table 2's network and schedule: Pointcept SpUNet-v1m1 at its full widths, from Pointcept
# configs/nuscenes/semseg-spunet-v1m1-0-base.py: its 0.05 m grid (input_stride 12 x 12 x 32 of the 0.6 x 0.6 x 1.6 m
# unified voxel), in_channels 4 = coord + strength, AdamW lr 2e-3 / weight decay 5e-3, OneCycle pct_start 0.04,
# div 10, final div 100, 50 epochs. The paper preset's encoder sizes are the VoxelNet's
# (conf/preset/paper/lidar.yaml); the SpUNet's are set back here.
#   python train.py experiment=paper_segmentation_lidar_spunet data=nuscenes data.root=... pretrained=RUN/pretrained.pt
defaults:
  - paper_segmentation_lidar                        # the paper schedule; below: what Pointcept's config changes
  - override /task: segmentation
  - override /modality: lidar
  - override /preset: paper
  - override /encoder: spunet_v1m1
  - _self_

encoder:
  input_stride: [12, 12, 32]     # 0.05 x 0.05 x 0.05 m: Pointcept's grid_size 0.05 (2160 x 2160 x 160 input voxels;
                                 # the U-Net pads to a multiple of 2^4, so any stride works)
  in_channels: 4
  channels: [32, 64, 128, 256]
  blocks_per_stage: [2, 3, 4, 6]
  neck_scales: 1
  out_channels: 96
task:
  unet:
    _target_: unipad.encoders.spunet_v1m1.SpUNetV1m1UNet
    decoder_channels: null
    decoder_blocks: null
  optimizer:
    weight_decay: 0.005
scheduler:
  pct_start: 0.04
trainer:
  max_epochs: 50
