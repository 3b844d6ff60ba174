"""Ray selection: which rays of a frame are rendered and supervised (the ``rays`` config group).

Every strategy maps a ``SensorBatch`` to a ``RayBundle`` with a fixed number of rays per
frame (padding rays have ``valid=False``), so the render head sees dense [B, R] tensors.
Randomness comes only from the ``torch.Generator`` passed in, which makes training
reproducible and resumable (the task seeds it from the global step).

Paper / official-code facts behind the defaults: 512 rays per camera view; depth-aware
rays go from the camera centre through projected LiDAR points, dropping points closer
than 3 m (xy) to the sensor; dilation takes every I-th pixel; random takes K pixels.
LiDAR pre-training uses the same camera rays (depth loss only); rays from the LiDAR origin
are for data without cameras (:class:`unipad.rays.auto.CameraOrLidarRays` picks per batch).

Depth targets never lie outside the volume: with a ``grid`` every strategy drops (LiDAR
points) or un-supervises (pixel rays: ``has_depth`` False, colour kept) targets outside the
grid box, because rendering stops at the box exit and such a target is unreachable.

Modules: ``camera`` (depth-aware, random and dilation camera rays), ``lidar_origin``,
``auto`` (camera rays when calibrated, else LiDAR-origin rays), ``full_image`` (every pixel of
one view, for the render panels), ``pixels`` (rays through chosen pixels) and ``bundle``
(budget checks, picking, the padded bundle).
"""
