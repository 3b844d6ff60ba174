"""Camera channels shared by every data source: nuScenes' six, in the devkit's order.

A sample's camera arrays (images [N, 3, H, W], lidar2img [N, 4, 4], ...) follow this order, or
the data module's subset of it (``camera_names``).
"""
from __future__ import annotations

CAMERA_NAMES: tuple[str, ...] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)

__all__ = ["CAMERA_NAMES"]
