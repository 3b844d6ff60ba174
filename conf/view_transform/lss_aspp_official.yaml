# The paper's LSS lift with the official details (Uni3DVoxelPoolDepth, UVTRSSL): frustum columns at the feature
# cells' top-left corners (arange(0, W, 32)), and the depth net's context from a 1x1 input projection that its
# depth branch also reads. The view transform of the paper camera / fusion experiments (experiment=paper_*).
defaults:
  - lss_aspp
  - _self_
frustum_anchor: corner
voxel_rounding: trunc
depth_net:
  context_from: input_proj
