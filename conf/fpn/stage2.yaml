# @package _global_
# A stride-8 lift with deep context: the FPN's top-down pass over stages 2-4 (indices 1..3), whose finest output
# (stride 8) the LSS view transform lifts (level 0). The CPU camera preset's neck: 192 x 352 px images give a
# 24 x 44 feature map whose frustum reaches >= 90 % of the in-view voxels up to 32 m (docs/benchmarks.md,
# "Lift coverage"); stage 3 alone (fpn=stage3, stride 16) reaches about two thirds.
encoder:
  out_indices: [1, 2, 3]
fpn:
  _target_: unipad.encoders.fpn.FPN
  in_channels: ['${encoder.dims[1]}', '${encoder.dims[2]}', '${encoder.dims[3]}']
  out_channels: 256
  num_outs: 3          # the transform lifts output 0 (stride 8); view_transform=bevformer reads all three
  start_level: 0
