"""Data contracts passed between components.

Dimension letters used in shape comments throughout the package:
    B batch, N cameras, C channels, Z/Y/X volume (height, width-y, length-x),
    H/W image rows/columns, R rays, S samples (intervals) per ray, P packed points,
    V voxels, M boxes.

Frames: every 3D coordinate is in the LiDAR (ego-sensor) frame, metres, x forward,
y left, z up for the synthetic world (nuScenes keeps its own LIDAR_TOP axes; nothing
here depends on the axis meaning). Ray directions are unit length and the "depth"
of a ray is the distance t along it, never camera z.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from unipad.geometry import VolumeGrid, points_in_voxel_mask


@dataclass
class SensorBatch:
    """One collated batch of sensor frames (no masking applied yet).

    Lightning moves it to the device like any dataclass (every tensor field, nested lists/dicts too).

    Attributes:
        points: [P, 3+F] packed LiDAR points, LiDAR frame, metres; the data sources give 6
            columns x, y, z, intensity, time_lag (s, 0 = keyframe point), ring
            (``unipad.data.points``), and an encoder with F input channels reads the first F.
        points_batch: [P] long, frame index of each point in 0..B-1 (sorted ascending).
        images: [B, N, 3, H, W] float in [0, 1], or None for LiDAR-only or calibration-only data.
        lidar2img: [B, N, 4, 4] LiDAR frame -> homogeneous pixel (u*z, v*z, z, 1), or None.
        cam2lidar: [B, N, 4, 4] camera (OpenCV: x right, y down, z forward) -> LiDAR frame.
        image_size: (H, W) in pixels of the images the calibrations belong to, with or without
            ``images`` (calibration-only data: the cameras exist, their images were not loaded);
            None without cameras.
        depth_maps: [B, N, H, W] exact camera z-depth in metres (0 = no surface), or None
            (real data has none; samplers then use projected LiDAR points).
        point_labels: [P] long lidarseg class in 0..16 (0 = ignore/noise), or None.
        boxes: list of B tensors [M_b, 9] (x, y, z, l, w, h, yaw, vx, vy); centre of the box,
            LiDAR frame, yaw about +z from +x.
        box_labels: list of B long tensors [M_b], detection class in 0..9.
        meta: list of B dicts (scene name, frame index, sample token, ...).
    """

    points: torch.Tensor
    points_batch: torch.Tensor
    images: torch.Tensor | None = None
    lidar2img: torch.Tensor | None = None
    cam2lidar: torch.Tensor | None = None
    depth_maps: torch.Tensor | None = None
    image_size: tuple[int, int] | None = None
    point_labels: torch.Tensor | None = None
    boxes: list[torch.Tensor] = field(default_factory=list)
    box_labels: list[torch.Tensor] = field(default_factory=list)
    meta: list[dict] = field(default_factory=list)

    @property
    def batch_size(self) -> int:
        return len(self.meta) if self.meta else int(self.points_batch.max()) + 1

    @property
    def image_hw(self) -> tuple[int, int] | None:
        """(H, W) of the images when loaded, else ``image_size`` (None without cameras)."""
        if self.images is not None:
            return tuple(self.images.shape[-2:])
        return None if self.image_size is None else tuple(self.image_size)


@dataclass
class RayBundle:
    """Rays to render, with their supervision.

    Attributes:
        origins: [B, R, 3] LiDAR frame, metres.
        directions: [B, R, 3] unit vectors.
        depth: [B, R] ground-truth distance along the ray in metres (undefined where
            ``has_depth`` is False).
        has_depth: [B, R] bool, the ray has a depth target (the paper's K+).
        rgb: [B, R, 3] ground-truth colour in [0, 1], or None.
        valid: [B, R] bool, the ray exists (False = padding when frames have fewer rays).
        masked: [B, R] bool or None, the ray's target point lies in a masked input region
            (used to report metrics separately for masked and visible regions).
    """

    origins: torch.Tensor
    directions: torch.Tensor
    depth: torch.Tensor
    has_depth: torch.Tensor
    valid: torch.Tensor
    rgb: torch.Tensor | None = None
    masked: torch.Tensor | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.origins.shape[:2])


@dataclass
class VoxelVolume:
    """Dense feature volume on a ``VolumeGrid``: features [B, C, Z, Y, X]."""

    features: torch.Tensor
    grid: VolumeGrid

    def __post_init__(self):
        if tuple(self.features.shape[-3:]) != self.grid.shape_zyx:
            raise ValueError(
                f"VoxelVolume: features spatial shape {tuple(self.features.shape[-3:])} "
                f"does not match grid shape (Z, Y, X) = {self.grid.shape_zyx}"
            )


@dataclass
class BranchOutput:
    """A modality branch's volume plus what it masked.

    Attributes:
        volume: features [B, C, Z, Y, X] on the unified grid.
        masked: [B, Z, Y, X] bool on the unified grid (True = masked input), or None when unmasked.
    """

    volume: VoxelVolume
    masked: torch.Tensor | None

    def points_masked(self, xyz: torch.Tensor) -> torch.Tensor | None:
        """Whether metric points xyz [B, R, 3] fall in masked unified voxels; [B, R] bool (None if unmasked)."""
        if self.masked is None:
            return None
        B, R, _ = xyz.shape
        batch = torch.arange(B, device=xyz.device).repeat_interleave(R)
        return points_in_voxel_mask(xyz.reshape(-1, 3), batch, self.masked, self.volume.grid).view(B, R)


@dataclass
class FieldOutput:
    """SDF field queried at sample points.

    Attributes:
        sdf: [B, R, S] signed distance in normalised scene units (metres * grid.scene_scale).
        rgb: [B, R, S, 3] colour in [0, 1], or None.
        gradients: [B, R, S, 3] d sdf / d x in the normalised frame, or None.
    """

    sdf: torch.Tensor
    rgb: torch.Tensor | None = None
    gradients: torch.Tensor | None = None


@dataclass
class RenderOutput:
    """Volume-rendering result per ray.

    Attributes:
        depth: [B, R] expected distance along the ray, metres.
        rgb: [B, R, 3] rendered colour, or None when colour was not requested.
        weights: [B, R, S] compositing weights w = T * alpha of the S intervals.
        accumulation: [B, R] sum of weights (opacity), <= 1.
        t_mid: [B, R, S] interval midpoints along the ray, metres.
        gradients: [B, R, S, 3] SDF gradients (for an eikonal term), or None.
    """

    depth: torch.Tensor
    weights: torch.Tensor
    accumulation: torch.Tensor
    t_mid: torch.Tensor
    rgb: torch.Tensor | None = None
    gradients: torch.Tensor | None = None


@dataclass(frozen=True)
class DevkitData:
    """Where a data module's nuScenes-format validation frames come from (``SensorDataModule.devkit_data``):
    ``root`` / ``version`` (devkit ``dataroot`` and table folder, e.g. ``v1.0-mini``) and ``val_split`` (a devkit
    split name, a list of scene names, or None). The evaluators score with nuscenes-devkit only when they get one."""

    root: Any
    version: str
    val_split: Any

