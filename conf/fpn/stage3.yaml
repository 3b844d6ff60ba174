# @package _global_
# FPN on stage 3 only (stride 16), one output: the paper's single-level neck moved one stage up for small
# CPU images (96 x 192 px gives a 3 x 6 stage-4 map). The backbone returns only that stage.
encoder:
  out_indices: [2]
fpn:
  _target_: unipad.encoders.fpn.FPN
  in_channels: ['${encoder.dims[2]}']
  out_channels: 256
  num_outs: 1
  start_level: 0
