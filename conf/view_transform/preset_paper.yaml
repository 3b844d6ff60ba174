# The default view transform at preset=paper: the paper's LSS lifting with the ASPP depth net, with the official
# lift details (Uni3DVoxelPoolDepth, UVTRSSL): frustum columns at the feature cells' top-left corners
# (arange(0, W, 32)), and the depth net's context from a 1x1 input projection that its depth branch also reads.
defaults:
  - lss_aspp
  - _self_
frustum_anchor: corner
depth_net:
  context_from: input_proj
