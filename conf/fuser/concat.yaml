# Concatenate the LiDAR and camera volumes, then Conv3d k3 + BN + ReLU.
_target_: unipad.necks.fusion.ConcatFusion
in_channels:
  - ${lidar_encoder.out_channels}
  - ${view_transform.out_channels}
out_channels: ${view_transform.out_channels}
