# Depth-aware rays topped up with colour-only pixel rays in views with few LiDAR points
# (the camera and fusion default, so every view carries RGB supervision).
defaults:
  - depth_aware

fill_pixels: true
