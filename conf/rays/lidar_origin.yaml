# Rays from the LiDAR origin to random LiDAR points (LiDAR-only pre-training).
_target_: unipad.rays.lidar_origin.LidarOriginRays
grid: ${grid}
rays_per_frame: ${budget.rays_per_frame}
min_range: 1.0
