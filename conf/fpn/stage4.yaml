# @package _global_
# FPN on stage 4 only (stride 32), one output: the official camera pre-training's neck (768 -> 256 for
# ConvNeXt-S). The backbone returns only that stage (encoder.out_indices), the view transform lifts level 0.
encoder:
  out_indices: [3]
fpn:
  _target_: unipad.encoders.fpn.FPN
  in_channels: ['${encoder.dims[3]}']
  out_channels: 256
  num_outs: 1
  start_level: 0
