# @package _global_
# Decoder depth (D_SDF, D_RGB) = (7, 5) for the paper's decoder-depth ablation.
renderer:
  field:
    sdf_layers: 7
    rgb_layers: 5
