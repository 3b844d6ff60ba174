# @package _global_
# segmentation_lidar on the paper's segmentation network, Pointcept SpUNet-v1m1 (conf/encoder/spunet_v1m1.yaml):
# the whole U-Net is the LiDAR encoder (part `lidar_encoder`, what `python train.py encoder=spunet_v1m1` pre-trains
# and exports), so the task's U-Net adds no layers.
#   python train.py experiment=segmentation_lidar_spunet pretrained=RUN/pretrained.pt
defaults:
  - segmentation_lidar                              # the recipe; below: the network
  - override /task: segmentation
  - override /modality: lidar
  - override /encoder: spunet_v1m1
  - _self_

task:
  unet:
    _target_: unipad.encoders.spunet_v1m1.SpUNetV1m1UNet
    decoder_channels: null       # SparseUNet's keys: the decoder is the encoder's (encoder.decoder_channels / _blocks)
    decoder_blocks: null
