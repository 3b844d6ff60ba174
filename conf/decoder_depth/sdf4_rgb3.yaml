# @package _global_
# Decoder depth (D_SDF, D_RGB) = (4, 3) for the paper's decoder-depth ablation.
renderer:
  field:
    sdf_layers: 4
    rgb_layers: 3
