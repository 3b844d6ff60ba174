# Rays from each camera through projected LiDAR points (the paper's depth-aware sampling).
_target_: unipad.rays.camera.DepthAwareRays
rays_per_view: ${budget.rays_per_view}
close_radius: 3.0
far_radius: 100.0
max_depth: 60.0       # tau: keep projected points with camera depth <= tau (metres)
fill_pixels: false    # top up sparse views with colour-only pixel rays (camera pre-training)
grid: ${grid}         # points outside the volume's box are never targets
