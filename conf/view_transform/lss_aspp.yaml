# The paper's camera lifting (the official camera pre-training's voxel pooling with depth): LSS on one
# feature level -- an ASPP depth net (BEVDepth-style, no DCN) predicts per feature cell a softmax over
# depth bins [1, 60) m step 0.5 and context features; depth x context at the frustum points (one column
# per feature cell, 32 px for stage-4 features) is sum-pooled into the unified voxels.
# Meant with a one-output FPN (fpn=stage4, the paper preset's default; fpn=stage3 on CPU).
_target_: unipad.view_transforms.lss.LSSViewTransform
grid: ${grid}
in_channels: ${fpn.out_channels}
out_channels: ${fpn.out_channels}
depth_bins: [1.0, 60.0, 0.5]   # [min, max, step] metres (camera z-depth)
level: 0                       # the FPN level lifted
frustum_anchor: centre         # frustum columns at the feature cells' centres; corner = top-left corners (official)
voxel_rounding: floor          # frustum point -> voxel: floor((p - min) / size); trunc = the official .int() (keeps points < 1 voxel below the grid)
num_convs: 0                   # no learnable 3D convs in pre-training (official); fine-tuning sets 3
depth_net:
  _target_: unipad.view_transforms.aspp_depth.ASPPDepthNet
  _partial_: true              # the transform fills in in_channels, depth_channels, context_channels
  mid_channels: null           # reduce-conv / residual-block width (null = in_channels)
  aspp_mid_channels: 96        # official
  num_blocks: 3
  rates: [1, 6, 12, 18]
  global_pool: true
  dropout: 0.5
  context_from: reduce         # context = 1x1 conv after the 3x3 reduce conv; input_proj = a 1x1 projection of the
                               # feature, which the depth branch then takes (official UVTRSSL.input_proj)
