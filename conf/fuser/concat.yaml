# Concatenate the LiDAR and camera volumes, then Conv3d k3 + BN + ReLU.
_target_: unipad.necks.fusion.ConcatFusion
in_channels:
  - ${lidar_dense.out_channels}   # the LiDAR branch's volume = the dense stage's output
  - ${view_transform.out_channels}
out_channels: ${view_transform.out_channels}
