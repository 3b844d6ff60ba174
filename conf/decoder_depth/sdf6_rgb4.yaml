# @package _global_
# Decoder depth (D_SDF, D_RGB) = (6, 4) for the paper's decoder-depth ablation.
renderer:
  field:
    sdf_layers: 6
    rgb_layers: 4
