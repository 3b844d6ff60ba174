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

from dataclasses import dataclass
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


def points_in_boxes(xyz: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """[P, M] bool: point p lies in box m (closed faces). xyz [P, >=3] and boxes [M, >=7] in the same frame.

    A point is inside when its offset from the centre, rotated by -yaw, is within (l/2, w/2, h/2).
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] < 3 or boxes.ndim != 2 or boxes.shape[1] < 7:
        raise ValueError(f"points_in_boxes: expected xyz [P, >=3] and boxes [M, >=7], got {list(xyz.shape)} and "
                         f"{list(boxes.shape)}")
    out = np.zeros((len(xyz), len(boxes)), dtype=bool)
    for m, (x, y, z, length, width, height, yaw) in enumerate(boxes[:, :7]):  # a loop over boxes: [P] memory
        d = xyz[:, :3] - (x, y, z)
        c, s = np.cos(yaw), np.sin(yaw)
        out[:, m] = ((np.abs(c * d[:, 0] + s * d[:, 1]) <= length / 2) & (np.abs(-s * d[:, 0] + c * d[:, 1]) <= width / 2)
                     & (np.abs(d[:, 2]) <= height / 2))
    return out


class Compose:
    """Apply ``transforms`` in order, passing the same ``rng`` to each.

    Args:
        transforms: callables ``(sample, rng) -> sample`` (Hydra builds them from a YAML list); None entries are
            dropped, so a list entry can be switched off by a null (e.g. an interpolation of an unset option).
    """

    def __init__(self, transforms: Sequence[Callable[..., Sample] | None] = ()) -> None:
        transforms = list(transforms or [])
        for i, t in enumerate(transforms):
            if t is not None and not callable(t):
                raise ValueError(f"Compose: transforms[{i}]: expected a callable transform, got {type(t).__name__}")
        self.transforms = [t for t in transforms if t is not None]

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


def transform_steps(dataset: Any) -> list:
    """The steps of the transform behind ``dataset`` (through ``Subset`` / class-balancing wrappers)."""
    base = dataset
    while (inner := getattr(base, "dataset", None) or getattr(base, "balanced_dataset", None)) is not None:
        base = inner
    t = getattr(base, "transform", None)
    return list(t.transforms) if isinstance(t, Compose) else [t]


def attach_steps(dataset: Any) -> list:
    """Call ``attach(dataset)`` on every step of the training set's transform that has one and return what they
    return: a step that needs the training set itself (GT-paste's object database, unipad/augment/gt_database.py)
    gets it here, before the loader's workers start, so the workers inherit it. ``dataset`` may be wrapped in
    ``Subset`` / class-balancing wrappers; the step receives it as given."""
    return [step.attach(dataset) for step in transform_steps(dataset) if hasattr(step, "attach")]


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
    """The paper's global augmentation: rotate about +z, scale, translate, then mirror x and/or y.

    The order is the official ``UnifiedRotScaleTransFlip``'s (rotation, scale, translation, flips). With the
    3x3 map M = F @ (s * Rz(theta)) (F = diag(+-1, +-1, 1)) and the shift F t (t the drawn translation),
    the 4x4 map M4 = [[M, F t], [0, 1]] is applied consistently:
      - points xyz -> M xyz + F t (features unchanged);
      - boxes: centre -> M centre + F t, (l, w, h) -> s (l, w, h), yaw -> heading of M's xy block
        applied to (cos yaw, sin yaw), velocity (vx, vy) -> M_xy (vx, vy);
      - cameras: cam2lidar -> M4 cam2lidar D with D = diag(1/s, 1/s, 1/s, 1), so its rotation
        part stays orthonormal (det -1 after an odd number of mirrors) and camera-frame
        coordinates are in the scaled metres; lidar2img -> K4 inv(cam2lidar'), which maps
        M p to the same pixel as p before, with its depth row scaled by s; depth_maps *= s;
      - ``aug_matrix`` [4, 4] float64 = M4 @ (previous aug_matrix or identity), to map
        predictions back (p_original = inv(aug_matrix) p).

    Draws from ``rng``: theta, scale, flip x, flip y (always, in this order), then the translation t ~
    N(0, translation_std) per axis only when some std is non-zero (so the default draws exactly as before).

    Args:
        rot_range: (min, max) rotation angle in radians, uniform (paper pre-training: +-0.3925; official
            LiDAR fine-tune: +-0.785).
        scale_range: (min, max) isotropic scale factor, uniform (pre-training 0.95..1.05; fine-tune 0.9..1.1).
        flip_x_prob: probability of mirroring x -> -x (official "vertical" flip; pre-training 0, fine-tune 0.5).
        flip_y_prob: probability of mirroring y -> -y (official "horizontal" flip).
        translation_std: (sx, sy, sz) metres, standard deviation of the Gaussian shift per axis (official
            fine-tune 0.5 each; 0 = no shift).
    """

    def __init__(
        self,
        rot_range: Sequence[float] = (-0.3925, 0.3925),
        scale_range: Sequence[float] = (0.95, 1.05),
        flip_x_prob: float = 0.5,
        flip_y_prob: float = 0.5,
        translation_std: Sequence[float] = (0.0, 0.0, 0.0),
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
        std = tuple(float(v) for v in translation_std)
        if len(std) != 3 or not all(np.isfinite(std)) or min(std) < 0:
            raise ValueError(f"GlobalRotScaleFlip: translation_std={list(std)}: expected (sx, sy, sz) metres >= 0")
        self.rot_range, self.scale_range = rot, scale
        self.flip_x_prob, self.flip_y_prob = float(flip_x_prob), float(flip_y_prob)
        self.translation_std = std

    def draw(self, rng: np.random.Generator) -> tuple[float, float, bool, bool]:
        """(theta, scale, flip_x, flip_y) drawn from ``rng`` (always four draws, in this order)."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"GlobalRotScaleFlip: rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        theta = float(rng.uniform(*self.rot_range))
        scale = float(rng.uniform(*self.scale_range))
        fx = bool(rng.random() < self.flip_x_prob)
        fy = bool(rng.random() < self.flip_y_prob)
        return theta, scale, fx, fy

    def draw_translation(self, rng: np.random.Generator) -> np.ndarray:
        """t [3] float64 ~ N(0, translation_std) (three draws), or zeros without a draw when every std is 0."""
        if not any(self.translation_std):
            return np.zeros(3)
        return rng.normal(0.0, self.translation_std).astype(np.float64)

    @staticmethod
    def matrix(theta: float, scale: float, flip_x: bool, flip_y: bool) -> np.ndarray:
        """The 3x3 map M = F @ (scale * Rz(theta)) in float64."""
        c, s = np.cos(theta), np.sin(theta)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        flip = np.diag([-1.0 if flip_x else 1.0, -1.0 if flip_y else 1.0, 1.0])
        return flip @ (scale * rot)

    @classmethod
    def matrix4(cls, theta: float, scale: float, flip_x: bool, flip_y: bool,
                translation: Sequence[float] | None = None) -> np.ndarray:
        """The 4x4 map M4 = [[M, F t], [0, 1]] in float64 (t = 0 when ``translation`` is None)."""
        m4 = np.eye(4)
        m4[:3, :3] = cls.matrix(theta, scale, flip_x, flip_y)
        if translation is not None:
            t = np.asarray(translation, dtype=np.float64).reshape(3)
            m4[:3, 3] = cls.matrix(0.0, 1.0, flip_x, flip_y) @ t  # shifted before the flips
        return m4

    def __call__(self, sample: Sample, rng: np.random.Generator | None = None) -> Sample:
        theta, scale, fx, fy = self.draw(rng)
        return self.apply(sample, theta, scale, fx, fy, self.draw_translation(rng))

    def apply(self, sample: Sample, theta: float, scale: float, flip_x: bool, flip_y: bool,
              translation: Sequence[float] | None = None) -> Sample:
        """Apply the augmentation with fixed parameters (see the class docstring); ``translation`` t [3] metres."""
        sample = _copy(sample)
        m4 = self.matrix4(theta, scale, flip_x, flip_y, translation)
        m = m4[:3, :3]

        def move(xyz: np.ndarray) -> np.ndarray:  # float64 [K, 3]; no shift added when t = 0 (bit-identical)
            out = xyz @ m.T
            return out + m4[:3, 3] if m4[:3, 3].any() else out

        if sample.get("points") is not None:
            p = _numpy(sample, "points")
            out = p.copy()
            out[:, :3] = move(p[:, :3].astype(np.float64)).astype(p.dtype)
            sample["points"] = out
        if sample.get("boxes") is not None:
            b = _numpy(sample, "boxes")
            bd = b.astype(np.float64)
            out = bd.copy()
            out[:, :3] = move(bd[:, :3])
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
                f"flip_x_prob={self.flip_x_prob}, flip_y_prob={self.flip_y_prob}, "
                f"translation_std={list(self.translation_std)})")


@dataclass(frozen=True)
class ViewDistortion:
    """The draw of :class:`PhotoMetricDistortion` for one view; None = that step skipped.

    Attributes:
        brightness: added to every channel, in 0..255 pixel levels.
        contrast_first: True = the contrast step runs before the HSV steps (mmdet3d's mode 1), else after them.
        contrast: factor multiplying every channel.
        saturation: factor multiplying the HSV saturation.
        hue: degrees added to the HSV hue (wrapped into [0, 360)).
        permutation: new channel order (out[c] = in[permutation[c]]).
    """

    brightness: float | None = None
    contrast_first: bool = False
    contrast: float | None = None
    saturation: float | None = None
    hue: float | None = None
    permutation: tuple[int, int, int] | None = None


def _check_range(name: str, values: Sequence[float]) -> tuple[float, float]:
    r = tuple(float(v) for v in values)
    if len(r) != 2 or not 0.0 <= r[0] <= r[1] or not all(np.isfinite(r)):
        raise ValueError(f"PhotoMetricDistortion: {name}={list(r)}: expected (min, max) with 0 <= min <= max")
    return r


class PhotoMetricDistortion:
    """mmdet3d's ``PhotoMetricDistortionMultiViewImage`` (the official camera fine-tunes), per view, values clipped.

    Each view draws independently from ``rng``, in mmdet3d's order, every step with probability 0.5:
    brightness (+ uniform(-brightness_delta, brightness_delta) levels); a coin choosing whether the contrast step
    (x uniform(contrast_range)) comes first or last; RGB -> HSV; saturation (x uniform(saturation_range));
    hue (+ uniform(-hue_delta, hue_delta) degrees, wrapped); HSV -> RGB; contrast (when last); a random channel
    permutation. Only ``images`` change (uint8 0..255, or float in [0, 1] as the data sets load them; the dtype is
    kept); geometry (calibrations, depth maps, boxes, points) is untouched. Unlike mmdet3d, which works on
    unclipped float 0..255 images, values are clipped to the valid range after every step (saturation to [0, 1]),
    so the colour conversions see valid colours and the output stays a valid image.

    Args:
        brightness_delta: in 0..255 pixel levels (official 32).
        contrast_range: (min, max) factor (official 0.5..1.5).
        saturation_range: (min, max) factor (official 0.5..1.5).
        hue_delta: degrees in [0, 180] (official 18).
    """

    def __init__(
        self,
        brightness_delta: float = 32.0,
        contrast_range: Sequence[float] = (0.5, 1.5),
        saturation_range: Sequence[float] = (0.5, 1.5),
        hue_delta: float = 18.0,
    ) -> None:
        if not 0.0 <= float(brightness_delta) <= 255.0:
            raise ValueError(f"PhotoMetricDistortion: brightness_delta={brightness_delta}: expected 0..255 levels")
        if not 0.0 <= float(hue_delta) <= 180.0:
            raise ValueError(f"PhotoMetricDistortion: hue_delta={hue_delta}: expected 0..180 degrees")
        self.brightness_delta, self.hue_delta = float(brightness_delta), float(hue_delta)
        self.contrast_range = _check_range("contrast_range", contrast_range)
        self.saturation_range = _check_range("saturation_range", saturation_range)

    def draw_view(self, rng: np.random.Generator) -> ViewDistortion:
        """One view's draw, in mmdet3d's order (coin, then value, per step)."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"PhotoMetricDistortion: rng: expected a numpy.random.Generator, got {type(rng).__name__}")

        def coin() -> bool:  # mmdet3d: random.randint(2)
            return bool(rng.integers(2))

        brightness = float(rng.uniform(-self.brightness_delta, self.brightness_delta)) if coin() else None
        contrast_first = coin()
        contrast = float(rng.uniform(*self.contrast_range)) if contrast_first and coin() else None
        saturation = float(rng.uniform(*self.saturation_range)) if coin() else None
        hue = float(rng.uniform(-self.hue_delta, self.hue_delta)) if coin() else None
        if not contrast_first and coin():
            contrast = float(rng.uniform(*self.contrast_range))
        permutation = tuple(int(i) for i in rng.permutation(3)) if coin() else None
        return ViewDistortion(brightness, contrast_first, contrast, saturation, hue, permutation)

    @staticmethod
    def apply_view(image: np.ndarray, p: ViewDistortion) -> np.ndarray:
        """Distort one RGB image [3, H, W] float32 in [0, 1] by the draw ``p``; returns float32 in [0, 1]."""
        x = np.ascontiguousarray(np.asarray(image, dtype=np.float32).transpose(1, 2, 0))  # [H, W, 3] for cv2

        def contrast(v: np.ndarray) -> np.ndarray:
            return v if p.contrast is None else np.clip(v * np.float32(p.contrast), 0.0, 1.0)

        if p.brightness is not None:
            x = np.clip(x + np.float32(p.brightness / 255.0), 0.0, 1.0)
        if p.contrast_first:
            x = contrast(x)
        if p.saturation is not None or p.hue is not None:
            hsv = cv2.cvtColor(x, cv2.COLOR_RGB2HSV)  # float32: H in [0, 360) degrees, S and V in [0, 1]
            if p.saturation is not None:
                hsv[..., 1] = np.clip(hsv[..., 1] * np.float32(p.saturation), 0.0, 1.0)
            if p.hue is not None:
                hsv[..., 0] = np.mod(hsv[..., 0] + np.float32(p.hue), np.float32(360.0))
            x = np.clip(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), 0.0, 1.0)
        if not p.contrast_first:
            x = contrast(x)
        if p.permutation is not None:
            x = x[..., list(p.permutation)]
        return np.ascontiguousarray(x.transpose(2, 0, 1))

    def __call__(self, sample: Sample, rng: np.random.Generator | None = None) -> Sample:
        sample = _copy(sample)
        if sample.get("images") is None:
            return sample
        _image_size(sample, "PhotoMetricDistortion")  # [N, 3, H, W] check
        images = sample["images"]
        draws = [self.draw_view(rng) for _ in range(images.shape[0])]
        sample["images"] = self.apply(images, draws)
        return sample

    def apply(self, images: np.ndarray, draws: Sequence[ViewDistortion]) -> np.ndarray:
        """Distort images [N, 3, H, W] (uint8, or float in [0, 1]) view by view; same shape and dtype."""
        if len(draws) != images.shape[0]:
            raise ValueError(f"PhotoMetricDistortion: {len(draws)} draws for {images.shape[0]} views")
        if images.dtype == np.uint8:
            out = np.stack([self.apply_view(im.astype(np.float32) / 255.0, p) for im, p in zip(images, draws)])
            return np.rint(out * 255.0).astype(np.uint8)
        if not np.issubdtype(images.dtype, np.floating):
            raise ValueError(f"PhotoMetricDistortion: sample key 'images': expected uint8 or float, got {images.dtype}")
        lo, hi = float(images.min(initial=0.0)), float(images.max(initial=0.0))
        if lo < 0.0 or hi > 1.0:
            raise ValueError(f"PhotoMetricDistortion: sample key 'images': float values in [{lo:.3g}, {hi:.3g}]; "
                             "expected [0, 1] (apply it before normalisation)")
        return np.stack([self.apply_view(im, p) for im, p in zip(images, draws)]).astype(images.dtype, copy=False)

    def __repr__(self) -> str:
        return (f"PhotoMetricDistortion(brightness_delta={self.brightness_delta}, "
                f"contrast_range={list(self.contrast_range)}, saturation_range={list(self.saturation_range)}, "
                f"hue_delta={self.hue_delta})")


__all__ = ["Compose", "ImageResize", "ImageCrop", "PointRangeFilter", "GlobalRotScaleFlip", "PhotoMetricDistortion",
           "ViewDistortion", "box_corners", "point_range_filter", "points_in_boxes", "transform_steps", "POINT_KEYS"]
