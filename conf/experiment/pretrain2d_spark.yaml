# @package _global_
# The SparK stand-in for the official camera pre-training's init (a SparK self-supervised ImageNet-1k ConvNeXt):
# masked image modelling of the ConvNeXt on the synthetic image pool (world seed 1000, disjoint from every 3D run).
#   python train.py experiment=pretrain2d_spark encoder=convnext_nano
# then: python train.py modality=camera encoder=convnext_nano encoder.init=stage encoder.weights=RUN/pretrained.pt
defaults:
  - pretrain2d_camera          # the 2D stage's recipe
  - override /task: pretrain2d
  - override /modality: camera
  - override /data: image_pool
  - override /pretext2d: spark
  - _self_
