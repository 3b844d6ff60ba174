"""The LiDAR pre-training default: camera rays when the batch is calibrated, else LiDAR-origin rays."""
from __future__ import annotations

import logging
from collections.abc import Callable

import torch

from unipad.rays.lidar_origin import LidarOriginRays
from unipad.types import RayBundle, SensorBatch

log = logging.getLogger("unipad")


class CameraOrLidarRays:
    """LiDAR pre-training rays: camera rays when the batch has camera calibrations, else LiDAR-origin rays.

    The paper (and the official LiDAR config) renders along camera rays through the projected
    LiDAR points, depth loss only; data without cameras falls back to rays from the LiDAR origin.
    The choice is made per batch and logged whenever it changes (once per run for one data set).

    Args:
        camera: the camera-ray strategy (e.g. :class:`unipad.rays.camera.DepthAwareRays` without colour fill).
        lidar: the LiDAR-origin strategy.
    """

    def __init__(self, camera: Callable[[SensorBatch, torch.Generator], RayBundle], lidar: LidarOriginRays):
        self.camera, self.lidar = camera, lidar
        self.last_choice: str | None = None

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        has_cameras = batch.lidar2img is not None and batch.cam2lidar is not None and batch.image_hw is not None
        choice = "camera" if has_cameras else "lidar_origin"
        if choice != self.last_choice:
            if has_cameras:
                log.info("ray sampler: camera rays through projected LiDAR points (%s, %d cameras)",
                         type(self.camera).__name__, batch.lidar2img.shape[1])
            else:
                log.info("ray sampler: rays from the LiDAR origin (the data has no camera calibration)")
            self.last_choice = choice
        return (self.camera if has_cameras else self.lidar)(batch, generator)
