"""Torch ``Dataset`` over nuScenes keyframe records (from the info cache), same sample dict as synthetic.

``__getitem__`` returns (LiDAR frame of the keyframe, metres; torch tensors unless noted):

    points [P, 6] float32 in the ``unipad.data.points`` layout: x, y, z, intensity (0..255),
        time_lag (s; 0 for the keyframe), ring (the file's 5th column); the keyframe's points first,
        in file order, then each earlier sweep motion-compensated into the keyframe LiDAR frame
        (see ``reader``); ``point_features`` (tuple of column names) documents it;
    point_labels [P] long: lidarseg labels 0..16 (0 = ignore) for keyframe points, 0 for sweep
        points (sweeps are unlabelled); present when every record has lidarseg;
    images [N, 3, H, W] float32 in [0, 1] (absent with ``load_images=False``: no JPEG is read);
        intrinsics [N, 3, 3], cam2lidar [N, 4, 4], lidar2img [N, 4, 4] float32 (OpenCV camera =
        nuScenes camera frame); image_size (H, W) tuple (the calibrated size, after any resize);
    boxes [M, 9] float32 (x, y, z, l, w, h, yaw, vx, vy); box_labels [M] long 0..9;
        box_attributes [M] long (index in ``categories.ATTRIBUTE_NAMES``, -1 = none);
        box_instance_ids, num_lidar_pts, num_radar_pts [M] long; box_velocity_valid [M] bool
        (False where the devkit gave NaN velocity, stored as 0); box_tokens (list of str);
    lidar2global / lidar2world (same matrix), lidar2ego, ego2global [4, 4] float64;
    timestamp (float, s), timestamp_us (int), scene, scene_token, sample_token, lidar_token (str),
    frame (int, index within the scene), cam_names (list of str), point_features (tuple of str);
    aug_matrix [4, 4] float64 after a ``GlobalRotScaleFlip``.

Train-time randomness comes only from ``transform(sample, rng)`` with
``rng = default_rng([aug_seed, epoch, index])``: pass ``(index, epoch)`` as the item (the data
module's sampler does) to vary it per epoch; a plain int index means epoch 0.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from unipad.data.nuscenes.reader import NOT_A_CATEGORY, POINT_DIM
from unipad.data.nuscenes.validate import POINT_BYTES, BadSampleError
from unipad.data.points import INTENSITY, NUM_POINT_COLUMNS, POINT_COLUMNS, RING, TIME_LAG
from unipad.data.sample import to_torch

log = logging.getLogger("unipad")

FILE_COLUMNS = ("x", "y", "z", "intensity", "ring")  # a nuScenes .pcd.bin row (POINT_DIM float32)


def to_point_layout(raw: np.ndarray, time_lag: float = 0.0) -> np.ndarray:
    """float32 [P, 6] ``unipad.data.points`` rows of .pcd.bin rows [P, 5] (x, y, z, intensity, ring)."""
    out = np.empty((len(raw), NUM_POINT_COLUMNS), dtype=np.float32)
    out[:, :INTENSITY + 1] = raw[:, :4]
    out[:, TIME_LAG] = time_lag
    out[:, RING] = raw[:, 4]
    return out


def read_points(path: Path) -> np.ndarray:
    """float32 [P, 5] of a ``.pcd.bin``, or a one-line BadSampleError (missing, empty, truncated)."""
    try:
        raw = np.fromfile(path, dtype=np.float32)
    except (OSError, ValueError) as e:
        raise BadSampleError(f"{path}: unreadable LiDAR file ({type(e).__name__}), expected float32 [P, 5]") from None
    if raw.size == 0 or raw.size % POINT_DIM:
        raise BadSampleError(f"{path}: {raw.size * 4} bytes, expected a non-empty multiple of {POINT_BYTES} "
                             f"({POINT_DIM} float32 per point)")
    pts = raw.reshape(-1, POINT_DIM)
    if not np.all(np.isfinite(pts)):
        raise BadSampleError(f"{path}: LiDAR file contains NaN or Inf")
    return pts


def read_image(path: Path, width: int, height: int) -> np.ndarray:
    """uint8 [3, H, W] RGB, fully decoded (a truncated body fails), of the expected size."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
            rgb = np.asarray(im.convert("RGB"))
    except FileNotFoundError:
        raise BadSampleError(f"{path}: missing camera image (a LiDAR-only copy of nuScenes? a LiDAR run reads "
                            "no image with data.load_images=false)") from None
    except Exception as e:  # PIL raises OSError, SyntaxError, UnidentifiedImageError ...
        msg = str(e).splitlines()[0] if str(e) else ""
        raise BadSampleError(f"{path}: unreadable image ({type(e).__name__}: {msg})") from None
    if rgb.shape[:2] != (height, width):
        raise BadSampleError(f"{path}: image is {rgb.shape[1]}x{rgb.shape[0]}, sample_data says width x height = "
                             f"{width}x{height}")
    return np.ascontiguousarray(rgb.transpose(2, 0, 1))


class NuScenesDataset(torch.utils.data.Dataset):
    """Samples of nuScenes keyframe records (see the module docstring for the sample dict).

    Args:
        root: data root the record paths are relative to.
        records: ``reader.sample_record`` dicts (from ``prepare.InfoCache.records``).
        cameras: camera channels to load, in this order ([] = LiDAR only, no camera keys).
        sweeps: LiDAR sweeps per sample including the keyframe (1 = keyframe only).
        sweep_min_distance: drop sweep points with |x| and |y| below this (metres; the ego vehicle's
            own returns); keyframe points are kept as they are.
        lidarseg_lut: uint8 [256] fine index -> label 0..16, or None (no point labels).
        transform: ``(sample, rng) -> sample`` on the numpy sample (e.g. ``transforms.Compose``), or None.
        on_bad_sample: "error" = raise the one-line problem; "skip" = log it and return the next good sample.
        aug_seed: seed of the per-sample transform generator.
        load_images: decode the camera JPEGs; False = calibrations only (intrinsics, cam2lidar,
            lidar2img, image_size from the calibrated width x height), no image file is opened.
    """

    def __init__(
        self,
        root: str | Path,
        records: Sequence[dict[str, Any]],
        cameras: Sequence[str] = (),
        sweeps: int = 1,
        sweep_min_distance: float = 1.0,
        lidarseg_lut: np.ndarray | None = None,
        transform: Callable[..., dict[str, Any]] | None = None,
        on_bad_sample: str = "error",
        aug_seed: int = 0,
        load_images: bool = True,
    ) -> None:
        if on_bad_sample not in ("error", "skip"):
            raise ValueError(f"on_bad_sample={on_bad_sample!r}: expected 'error' or 'skip'")
        if isinstance(sweeps, bool) or int(sweeps) != sweeps or sweeps < 1:
            raise ValueError(f"sweeps={sweeps!r}: expected an integer >= 1 (1 = keyframe only)")
        self.root = Path(root)
        self.records = list(records)
        if not self.records:
            raise ValueError("records=[]: expected at least one keyframe")
        self.cameras = list(cameras)
        self.sweeps = int(sweeps)
        self.sweep_min_distance = float(sweep_min_distance)
        with_seg = lidarseg_lut is not None and all(r.get("lidarseg_path") for r in self.records)
        if lidarseg_lut is not None and not with_seg:
            log.warning("nuScenes: some keyframes have no lidarseg labels; point_labels are left out")
        self.lidarseg_lut = np.asarray(lidarseg_lut, dtype=np.int64) if with_seg else None
        self.transform = transform
        self.on_bad_sample = on_bad_sample
        self.aug_seed = int(aug_seed)
        self.load_images = bool(load_images)
        self.skipped: dict[int, str] = {}  # index -> problem (this process's view)

    @property
    def point_features(self) -> tuple[str, ...]:
        return POINT_COLUMNS

    def __len__(self) -> int:
        return len(self.records)

    # -- loading --------------------------------------------------------------

    def _points(self, rec: dict[str, Any]) -> tuple[np.ndarray, np.ndarray | None]:
        key = read_points(self.root / rec["lidar_path"])
        labels = None
        if self.lidarseg_lut is not None:
            seg_path = self.root / rec["lidarseg_path"]
            raw = np.fromfile(seg_path, dtype=np.uint8) if seg_path.is_file() else None
            if raw is None or len(raw) != len(key):
                got = "missing" if raw is None else f"{len(raw)} labels"
                raise BadSampleError(f"{seg_path}: {got}, expected one uint8 label per LiDAR point ({len(key)})")
            mapped = self.lidarseg_lut[raw]
            bad = np.flatnonzero(mapped == NOT_A_CATEGORY)
            if len(bad):
                raise BadSampleError(f"{seg_path}: label {int(raw[bad[0]])} at point {int(bad[0])} ({len(bad)} points) is "
                                     "not a lidarseg index of the data set's category.json")
            labels = [mapped]
        clouds = [to_point_layout(key)]
        for sw in rec["sweeps"][: self.sweeps - 1]:
            p = read_points(self.root / sw["path"])
            far = ~((np.abs(p[:, 0]) < self.sweep_min_distance) & (np.abs(p[:, 1]) < self.sweep_min_distance))
            p = to_point_layout(p[far], (rec["timestamp"] - sw["timestamp"]) * 1e-6)
            t = np.asarray(sw["sensor2lidar"], dtype=np.float64)
            p[:, :3] = (p[:, :3].astype(np.float64) @ t[:3, :3].T + t[:3, 3]).astype(np.float32)
            clouds.append(p)
            if labels is not None:
                labels.append(np.zeros(len(p), np.int64))
        pts = np.concatenate(clouds).astype(np.float32, copy=False)
        return pts, None if labels is None else np.concatenate(labels)

    def load_sample(self, index: int, epoch: int = 0) -> dict[str, Any]:
        """The numpy sample of ``index`` after the transform (BadSampleError on a bad file, or when no finite point is
        left after the transform: a keyframe with no point inside the volume is a bad sample too)."""
        rec = self.records[index]
        points, labels = self._points(rec)
        out: dict[str, Any] = {"points": points}
        if labels is not None:
            out["point_labels"] = labels
        if self.cameras:
            cams = []
            for name in self.cameras:
                cam = rec["cams"].get(name)
                if cam is None:
                    raise BadSampleError(f"{self.root / rec['lidar_path']}: sample {rec['sample_token']} has no "
                                         f"{name} image")
                cams.append(cam)
            sizes = {(int(c["height"]), int(c["width"])) for c in cams}
            if len(sizes) != 1:
                raise BadSampleError(f"{self.root / rec['lidar_path']}: sample {rec['sample_token']} has cameras of "
                                     f"different sizes {sorted(sizes)} (H, W), expected one size")
            out["image_size"] = sizes.pop()
            if self.load_images:
                out["images"] = np.stack([read_image(self.root / c["path"], c["width"], c["height"]) for c in cams])
            k = np.stack([c["intrinsic"] for c in cams]).astype(np.float64)
            c2l = np.stack([c["cam2lidar"] for c in cams]).astype(np.float64)
            k4 = np.tile(np.eye(4), (len(cams), 1, 1))
            k4[:, :3, :3] = k
            out.update(intrinsics=k, cam2lidar=c2l, lidar2img=k4 @ np.linalg.inv(c2l))
        out.update(
            boxes=rec["boxes"].astype(np.float64),
            box_labels=rec["box_labels"], box_attributes=rec["box_attributes"],
            box_instance_ids=rec["box_instance_ids"], num_lidar_pts=rec["num_lidar_pts"],
            num_radar_pts=rec["num_radar_pts"], box_velocity_valid=rec["box_velocity_valid"],
            box_tokens=list(rec["box_tokens"]),
            lidar2global=rec["lidar2global"].copy(), lidar2world=rec["lidar2global"].copy(),
            lidar2ego=rec["lidar2ego"].copy(), ego2global=rec["ego2global"].copy(),
            timestamp=rec["timestamp"] * 1e-6, timestamp_us=int(rec["timestamp"]), scene=rec["scene_name"],
            scene_token=rec["scene_token"], sample_token=rec["sample_token"], lidar_token=rec["lidar_token"],
            frame=int(rec["frame"]), cam_names=list(self.cameras), point_features=self.point_features,
        )
        if self.transform is not None:
            out = self.transform(out, np.random.default_rng([self.aug_seed, int(epoch), int(index)]))
        pts = np.asarray(out["points"])
        if len(pts) == 0 or not np.all(np.isfinite(pts[:, :3])):  # a bad sample like a bad file (skip or error)
            what = "no LiDAR point left" if len(pts) == 0 else "non-finite point coordinates"
            raise BadSampleError(f"{self.root / rec['lidar_path']}: sample {rec['sample_token']}: {what} after the "
                                 f"transforms (point range / augmentation); expected points inside the volume")
        return out

    def __getitem__(self, item: int | tuple[int, int]) -> dict[str, Any]:
        index, epoch = (item if isinstance(item, tuple) else (item, 0))
        index = int(index)
        if not -len(self) <= index < len(self):
            raise IndexError(f"index={index}: dataset has {len(self)} samples")
        index %= len(self)
        for attempt in range(len(self)):
            i = (index + attempt) % len(self)
            if i in self.skipped:
                continue
            try:
                return to_torch(self.load_sample(i, epoch))
            except BadSampleError as e:
                if self.on_bad_sample == "error":
                    raise
                self.skipped[i] = str(e)
                log.warning("nuScenes: skipping bad sample %s (%d skipped so far in this process): %s",
                            self.records[i]["sample_token"], len(self.skipped), e)
        raise ValueError(f"nuScenes: every one of the {len(self)} samples is bad (first: "
                         f"{next(iter(self.skipped.values()))})")


__all__ = ["NuScenesDataset", "read_points", "read_image", "to_point_layout", "FILE_COLUMNS"]
