# @package _global_
# The supervised stand-in for the official scratch baseline's init (a supervised ImageNet-1k ConvNeXt): per-pixel
# classes of the synthetic image pool (world seed 1000, disjoint from every 3D run).
#   python train.py experiment=pretrain2d_semantic encoder=convnext_nano
# then: python train.py task=detection modality=camera data=synthetic_nuscenes encoder=convnext_nano \
#   encoder.init=stage encoder.weights=RUN/pretrained.pt
defaults:
  - pretrain2d_camera          # the 2D stage's recipe
  - override /task: pretrain2d
  - override /modality: camera
  - override /data: image_pool
  - override /pretext2d: semantic
  - _self_
