# @package _global_
# The FCOS3D-style stand-in for the paper's monocular-3D-detector init (Table 3, FCOS3D): supervised monocular 3D
# detection of the ConvNeXt on single camera images of the synthetic world, with the frames' 3D boxes projected
# into each camera. Its own world seed (1001): disjoint from every 3D run (seeds < 1000) and from the other 2D
# stages' pool (1000).
#   python train.py experiment=pretrain2d_mono3d encoder=convnext_nano
# then: python train.py task=detection modality=camera data=synthetic_nuscenes encoder=convnext_nano \
#   encoder.init=stage encoder.weights=RUN/pretrained.pt
defaults:
  - pretrain2d_camera          # the 2D stage's recipe
  - override /task: pretrain2d
  - override /modality: camera
  - override /data: image_pool  # its sizes (conf/preset/*/data_image_pool.yaml); the items below add the boxes
  - override /pretext2d: mono3d
  - _self_
task:
  _target_: unipad.tasks.pretrain2d_mono3d.Mono3DImagePretrainTask
data:
  _target_: unipad.data.synthetic.mono3d_pool.Mono3DPoolDataModule
  seed: 1001
