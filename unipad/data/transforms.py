"""Per-sample transforms shared by every data source (numpy sample dicts, before collation).

A transform is a small object with ``__call__(sample, rng=None) -> sample``; ``sample`` is the
per-frame dict of ``unipad.data.collate`` with numpy arrays (LiDAR frame, metres):

    points [P, 3+F] (``unipad.data.points`` layout), point_labels / point_instances [P];
    images [N, 3, H, W] (uint8 or float), depth_maps [N, H, W] camera z-depth (0 = none),
    intrinsics [N, 3, 3], lidar2img [N, 4, 4], cam2lidar [N, 4, 4] (OpenCV camera -> LiDAR),
    image_size (H, W) of the images, also present without them (calibration-only samples);
    boxes [M, 9] (x, y, z, l, w, h, yaw, vx, vy).

Missing keys are skipped, so the same transform serves LiDAR-only and camera samples. The
input dict is not modified; a new dict is returned. Random transforms draw only from the
``rng`` argument (a ``numpy.random.Generator`` the dataset seeds per sample), never from
global state. Pixel convention: continuous pixel coordinates with pixel (r, c) covering
[c, c+1) x [r, r+1) (centre at c + 0.5), so a resize by s maps u -> s * u exactly.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

import cv2
import numpy as np

Sample = dict[str, Any]

POINT_KEYS = ("points", "point_labels", "point_instances")


def _copy(sample: Sample) -> Sample:
    if not isinstance(sample, dict):
        raise ValueError(f"transform: sample: expected a dict, got {type(sample).__name__}")
    return dict(sample)


def _numpy(sample: Sample, key: str) -> np.ndarray:
    value = sample[key]
    if not isinstance(value, np.ndarray):
        raise ValueError(f"transform: sample key '{key}': expected a numpy array, got {type(value).__name__} "
                         f"(apply transforms before converting to torch)")
    return value


def _wrap_angle(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners [M, 8, 3] of boxes [M, >=7] (x, y, z, l, w, h, yaw; centre, yaw about +z from +x).

    Corner k has local offsets (+-l/2, +-w/2, +-h/2) with the bits of k choosing the signs
    (bit 0 -> x, bit 1 -> y, bit 2 -> z).
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] < 7:
        raise ValueError(f"box_corners: boxes: expected [M, >=7], got {list(boxes.shape)}")
    k = np.arange(8)
    signs = np.stack([(k & 1) * 2 - 1, ((k >> 1) & 1) * 2 - 1, ((k >> 2) & 1) * 2 - 1], axis=1) * 0.5  # [8, 3]
    local = signs[None] * boxes[:, None, 3:6]  # [M, 8, 3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    x = c[:, None] * local[..., 0] - s[:, None] * local[..., 1]
    y = s[:, None] * local[..., 0] + c[:, None] * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1) + boxes[:, None, :3]


class Compose:
    """Apply ``transforms`` in order, passing the same ``rng`` to each.

    Args:
        transforms: callables ``(sample, rng) -> sample`` (Hydra builds them from a YAML list).
    """

    def __init__(self, transforms: Sequence[Callable[..., Sample]] = ()) -> None:
        transforms = list(transforms or [])
        for i, t in enumerate(transforms):
            if not callable(t):
                raise ValueError(f"Compose: transforms[{i}]: expected a callable transform, got {type(t).__name__}")
        self.transforms = transforms

    def __call__(self, sample: Sample, rng: np.random.Generator | None = None) -> Sample:
        for t in self.transforms:
            sample = t(sample, rng)
        return sample

    def __len__(self) -> int:
        return len(self.transforms)

    def __repr__(self) -> str:
        return f"Compose({self.transforms!r})"


def _image_size(sample: Sample, who: str) -> tuple[int, int] | None:
    """(H, W) of the sample's images, else its ``image_size`` (calibration only), else None (no cameras)."""
    size = None if sample.get("image_size") is None else tuple(int(v) for v in sample["image_size"])
    if sample.get("images") is None:
        return size
    images = _numpy(sample, "images")
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"{who}: sample key 'images': expected [N, 3, H, W], got {list(images.shape)}")
    hw = tuple(int(v) for v in images.shape[2:])
    if size is not None and size != hw:
        raise ValueError(f"{who}: sample key 'image_size'={list(size)} differs from the images' {list(hw)}")
    return hw


def _apply_pixel_map(sample: Sample, a3: np.ndarray) -> None:
    """Left-multiply the pixel side of the camera model by the affine pixel map ``a3`` [3, 3]."""
    if "intrinsics" in sample:
        k = _numpy(sample, "intrinsics")
        sample["intrinsics"] = (a3 @ k.astype(np.float64)).astype(k.dtype)
    if "lidar2img" in sample:
        m = _numpy(sample, "lidar2img")
        a4 = np.eye(4)
        a4[:3, :3] = a3
        sample["lidar2img"] = (a4 @ m.astype(np.float64)).astype(m.dtype)


class ImageResize:
    """Resize every camera image (and depth map) to ``size`` = (H, W); intrinsics follow.

    The pixel map is u' = u * W'/W, v' = v * H'/H (exact for the pixel-area convention), so
    ``intrinsics`` rows 0/1 and ``lidar2img`` rows 0/1 are scaled; ``cam2lidar`` is unchanged.
    Images use area interpolation when shrinking and bilinear when enlarging; depth maps use
    nearest neighbour (their values, camera z in metres, are unchanged). A calibration-only
    sample (``image_size`` without images) gets the same camera matrices and ``image_size``.

    Args:
        size: target (height, width) in pixels.
    """

    def __init__(self, size: Sequence[int]) -> None:
        size = tuple(int(v) for v in size)
        if len(size) != 2 or min(size) < 1:
            raise ValueError(f"ImageResize: size={list(size)}: expected (height, width) with both >= 1")
        self.size = size

    def __call__(self, sample: Sample, rng: np.random.Generator | None = None) -> Sample:
        sample = _copy(sample)
        hw = _image_size(sample, "ImageResize")
        if hw is None:
            return sample
        (h0, w0), (h1, w1) = hw, self.size
        if (h0, w0) == (h1, w1):
            return sample
        sample["image_size"] = (h1, w1)
        if sample.get("images") is not None:
            images = sample["images"]
            interp = cv2.INTER_AREA if h1 * w1 < h0 * w0 else cv2.INTER_LINEAR
            # cv2 works on [H, W, C]; one call per camera (N = 6)
            out = np.stack([cv2.resize(np.ascontiguousarray(im.transpose(1, 2, 0)), (w1, h1), interpolation=interp)
                            .transpose(2, 0, 1) for im in images])
            sample["images"] = out.astype(images.dtype, copy=False)
        if sample.get("depth_maps") is not None:
            d = _numpy(sample, "depth_maps")
            sample["depth_maps"] = np.stack([cv2.resize(x, (w1, h1), interpolation=cv2.INTER_NEAREST) for x in d])
        _apply_pixel_map(sample, np.diag([w1 / w0, h1 / h0, 1.0]))
        return sample

    def __repr__(self) -> str:
        return f"ImageResize(size={list(self.size)})"


class ImageCrop:
    """Crop every camera image (and depth map) to rows [top, top+height), cols [left, left+width).

    The principal point shifts by (-left, -top); ``intrinsics`` and ``lidar2img`` follow (also for a
    calibration-only sample, whose ``image_size`` becomes (height, width)).

    Args:
        top: first kept row.
        left: first kept column.
        height: kept rows.
        width: kept columns.
    """

    def __init__(self, top: int, left: int, height: int, width: int) -> None:
        for name, v, lo in (("top", top, 0), ("left", left, 0), ("height", height, 1), ("width", width, 1)):
            if isinstance(v, bool) or int(v) != v or v < lo:
                raise ValueError(f"ImageCrop: {name}={v!r}: expected an integer >= {lo}")
        self.top, self.left, self.height, self.width = int(top), int(left), int(height), int(width)

    def __call__(self, sample: Sample, rng: np.random.Generator | None = None) -> Sample:
        sample = _copy(sample)
        hw = _image_size(sample, "ImageCrop")
        if hw is None:
            return sample
        h0, w0 = hw
        if self.top + self.height > h0 or self.left + self.width > w0:
            raise ValueError(f"ImageCrop: window rows {self.top}..{self.top + self.height}, cols {self.left}.."
                             f"{self.left + self.width} exceeds the image size {h0}x{w0}")
        rows = slice(self.top, self.top + self.height)
        cols = slice(self.left, self.left + self.width)
        sample["image_size"] = (self.height, self.width)
        if sample.get("images") is not None:
            sample["images"] = np.ascontiguousarray(sample["images"][..., rows, cols])
        if sample.get("depth_maps") is not None:
            sample["depth_maps"] = np.ascontiguousarray(_numpy(sample, "depth_maps")[..., rows, cols])
        a3 = np.eye(3)
        a3[0, 2], a3[1, 2] = -self.left, -self.top
        _apply_pixel_map(sample, a3)
        return sample

    def __repr__(self) -> str:
        return f"ImageCrop(top={self.top}, left={self.left}, height={self.height}, width={self.width})"


class PointRangeFilter:
    """Keep points with x0 <= x < x1, y0 <= y < y1, z0 <= z < z1 (and their per-point labels).

    Args:
        pc_range: (x0, y0, z0, x1, y1, z1) in the LiDAR frame, metres (e.g. ``${grid.pc_range}``).
    """

    def __init__(self, pc_range: Sequence[float]) -> None:
        r = np.asarray([float(v) for v in pc_range], dtype=np.float64)
        if r.shape != (6,) or not np.all(r[:3] < r[3:]):
            raise ValueError(f"PointRangeFilter: pc_range={r.tolist()}: expected (x0, y0, z0, x1, y1, z1) "
                             f"with min < max")
        self.pc_range = r

    def __call__(self, sample: Sample, rng: np.random.Generator | None = None) -> Sample:
        sample = _copy(sample)
        pts = _numpy(sample, "points")
        xyz = pts[:, :3]
        keep = np.all((xyz >= self.pc_range[:3]) & (xyz < self.pc_range[3:]), axis=1)
        for k in POINT_KEYS:
            if sample.get(k) is not None:
                sample[k] = _numpy(sample, k)[keep]
        return sample

    def __repr__(self) -> str:
        return f"PointRangeFilter(pc_range={self.pc_range.tolist()})"


def point_range_filter(point_range: Sequence[float] | None, key: str = "point_range") -> PointRangeFilter | None:
    """The filter of a DataModule's ``point_range`` option (None = no filter), or a one-line ValueError naming ``key``."""
    if point_range is None:
        return None
    try:
        return PointRangeFilter(point_range)
    except (TypeError, ValueError):
        try:
            shown = list(point_range)  # a Hydra ListConfig prints as a plain list
        except TypeError:
            shown = point_range
        raise ValueError(f"{key}={shown}: expected (x0, y0, z0, x1, y1, z1) in metres with min < max, or null") from None


class GlobalRotScaleFlip:
    """The paper's global augmentation: rotate about +z, scale, then mirror x and/or y.

    With the 3x3 map M = F @ (s * Rz(theta)) (F = diag(+-1, +-1, 1)), applied consistently:
      - points xyz -> M xyz (features unchanged);
      - boxes: centre -> M centre, (l, w, h) -> s (l, w, h), yaw -> heading of M's xy block
        applied to (cos yaw, sin yaw), velocity (vx, vy) -> M_xy (vx, vy);
      - cameras: cam2lidar -> M4 cam2lidar D with D = diag(1/s, 1/s, 1/s, 1), so its rotation
        part stays orthonormal (det -1 after an odd number of mirrors) and camera-frame
        coordinates are in the scaled metres; lidar2img -> K4 inv(cam2lidar'), which maps
        M p to the same pixel as p before, with its depth row scaled by s; depth_maps *= s;
      - ``aug_matrix`` [4, 4] float64 = M4 @ (previous aug_matrix or identity), to map
        predictions back (p_original = inv(aug_matrix) p).

    Args:
        rot_range: (min, max) rotation angle in radians, uniform (paper: +-0.3925).
        scale_range: (min, max) isotropic scale factor, uniform (paper: 0.95..1.05).
        flip_x_prob: probability of mirroring x -> -x.
        flip_y_prob: probability of mirroring y -> -y.
    """

    def __init__(
        self,
        rot_range: Sequence[float] = (-0.3925, 0.3925),
        scale_range: Sequence[float] = (0.95, 1.05),
        flip_x_prob: float = 0.5,
        flip_y_prob: float = 0.5,
    ) -> None:
        rot = tuple(float(v) for v in rot_range)
        scale = tuple(float(v) for v in scale_range)
        if len(rot) != 2 or not rot[0] <= rot[1] or not all(np.isfinite(rot)):
            raise ValueError(f"GlobalRotScaleFlip: rot_range={list(rot)}: expected finite (min, max) with min <= max")
        if len(scale) != 2 or not 0 < scale[0] <= scale[1] or not all(np.isfinite(scale)):
            raise ValueError(f"GlobalRotScaleFlip: scale_range={list(scale)}: expected (min, max) with 0 < min <= max")
        for name, p in (("flip_x_prob", flip_x_prob), ("flip_y_prob", flip_y_prob)):
            if not 0.0 <= float(p) <= 1.0:
                raise ValueError(f"GlobalRotScaleFlip: {name}={p}: expected a probability in [0, 1]")
        self.rot_range, self.scale_range = rot, scale
        self.flip_x_prob, self.flip_y_prob = float(flip_x_prob), float(flip_y_prob)

    def draw(self, rng: np.random.Generator) -> tuple[float, float, bool, bool]:
        """(theta, scale, flip_x, flip_y) drawn from ``rng`` (always four draws, in this order)."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"GlobalRotScaleFlip: rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        theta = float(rng.uniform(*self.rot_range))
        scale = float(rng.uniform(*self.scale_range))
        fx = bool(rng.random() < self.flip_x_prob)
        fy = bool(rng.random() < self.flip_y_prob)
        return theta, scale, fx, fy

    @staticmethod
    def matrix(theta: float, scale: float, flip_x: bool, flip_y: bool) -> np.ndarray:
        """The 3x3 map M = F @ (scale * Rz(theta)) in float64."""
        c, s = np.cos(theta), np.sin(theta)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        flip = np.diag([-1.0 if flip_x else 1.0, -1.0 if flip_y else 1.0, 1.0])
        return flip @ (scale * rot)

    def __call__(self, sample: Sample, rng: np.random.Generator | None = None) -> Sample:
        theta, scale, fx, fy = self.draw(rng)
        return self.apply(sample, theta, scale, fx, fy)

    def apply(self, sample: Sample, theta: float, scale: float, flip_x: bool, flip_y: bool) -> Sample:
        """Apply the augmentation with fixed parameters (see the class docstring)."""
        sample = _copy(sample)
        m = self.matrix(theta, scale, flip_x, flip_y)
        m4 = np.eye(4)
        m4[:3, :3] = m
        if sample.get("points") is not None:
            p = _numpy(sample, "points")
            out = p.copy()
            out[:, :3] = (p[:, :3].astype(np.float64) @ m.T).astype(p.dtype)
            sample["points"] = out
        if sample.get("boxes") is not None:
            b = _numpy(sample, "boxes")
            bd = b.astype(np.float64)
            out = bd.copy()
            out[:, :3] = bd[:, :3] @ m.T
            out[:, 3:6] = bd[:, 3:6] * scale
            heading = np.stack([np.cos(bd[:, 6]), np.sin(bd[:, 6])], axis=1) @ m[:2, :2].T
            out[:, 6] = _wrap_angle(np.arctan2(heading[:, 1], heading[:, 0]))
            if b.shape[1] >= 9:
                out[:, 7:9] = bd[:, 7:9] @ m[:2, :2].T
            sample["boxes"] = out.astype(b.dtype)
        if sample.get("cam2lidar") is not None:
            c2l = _numpy(sample, "cam2lidar")
            d = np.diag([1.0 / scale, 1.0 / scale, 1.0 / scale, 1.0])
            sample["cam2lidar"] = (m4 @ c2l.astype(np.float64) @ d).astype(c2l.dtype)
        if sample.get("lidar2img") is not None:
            l2i = _numpy(sample, "lidar2img")
            s4 = np.diag([scale, scale, scale, 1.0])  # commutes with the block-diagonal K4
            sample["lidar2img"] = (s4 @ l2i.astype(np.float64) @ np.linalg.inv(m4)).astype(l2i.dtype)
        if sample.get("depth_maps") is not None:
            dm = _numpy(sample, "depth_maps")
            sample["depth_maps"] = (dm * scale).astype(dm.dtype)
        prev = sample.get("aug_matrix")
        sample["aug_matrix"] = m4 @ (np.eye(4) if prev is None else np.asarray(prev, dtype=np.float64))
        return sample

    def __repr__(self) -> str:
        return (f"GlobalRotScaleFlip(rot_range={list(self.rot_range)}, scale_range={list(self.scale_range)}, "
                f"flip_x_prob={self.flip_x_prob}, flip_y_prob={self.flip_y_prob})")


__all__ = ["Compose", "ImageResize", "ImageCrop", "PointRangeFilter", "GlobalRotScaleFlip", "box_corners",
           "point_range_filter", "POINT_KEYS"]
