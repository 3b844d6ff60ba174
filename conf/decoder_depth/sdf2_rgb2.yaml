# @package _global_
# Decoder depth (D_SDF, D_RGB) = (2, 2) for the paper's decoder-depth ablation.
renderer:
  field:
    sdf_layers: 2
    rgb_layers: 2
