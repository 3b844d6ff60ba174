# The LiDAR pre-training default: camera rays through projected LiDAR points (depth_aware, no colour fill:
# depth loss only) when the data has camera calibrations (the paper and the official LiDAR config), rays from
# the LiDAR origin (lidar_origin) otherwise. The choice is logged ("ray sampler: ...").
defaults:
  - depth_aware@camera
  - lidar_origin@lidar
  - _self_

_target_: unipad.rays.auto.CameraOrLidarRays
