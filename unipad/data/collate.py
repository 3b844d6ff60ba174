"""Collate per-frame sample dicts into a ``SensorBatch`` (shared by every data source).

A sample is a mapping with (torch tensors or numpy arrays; LiDAR frame, metres):
    points [P, 3+F] float (required, P >= 1, finite);
    point_labels [P] int (optional, all samples or none);
    images [N, 3, H, W] float in [0, 1] or uint8 (optional, all samples or none);
    lidar2img [N, 4, 4] (required with images; without them, a calibration-only sample), with
    image_size (H, W) (required for calibration-only samples; must equal the images' size when
    both are given), cam2lidar [N, 4, 4] and depth_maps [N, H, W] (optional, all or none);
    boxes [M, 9] and box_labels [M] (optional; missing = no boxes).
Every other key (scene, frame, timestamp, lidar2world, cam_names, intrinsics, num_lidar_pts,
sample_token, ...) is passed through unchanged into that frame's ``meta`` dict.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch

from unipad.types import SensorBatch

BATCH_KEYS = ("points", "point_labels", "images", "lidar2img", "cam2lidar", "depth_maps", "image_size", "boxes",
              "box_labels")


def _tensor(i: int, key: str, value: Any) -> torch.Tensor:
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, torch.Tensor):
        return value
    raise ValueError(
        f"collate_frames: sample {i} key '{key}': expected a tensor or numpy array, got {type(value).__name__}"
    )


def _check_finite(i: int, key: str, t: torch.Tensor) -> None:
    if t.is_floating_point() and not bool(torch.isfinite(t).all()):
        raise ValueError(f"collate_frames: sample {i} key '{key}': contains NaN or Inf")


def _optional_all(samples: Sequence[Mapping[str, Any]], key: str) -> bool:
    present = [s.get(key) is not None for s in samples]
    if any(present) and not all(present):
        missing = present.index(False)
        raise ValueError(f"collate_frames: key '{key}' is missing in sample {missing} but present in others")
    return all(present)


def _stack_matrices(samples: Sequence[Mapping[str, Any]], key: str, n: int) -> torch.Tensor:
    out = []
    for i, s in enumerate(samples):
        m = _tensor(i, key, s[key])
        if tuple(m.shape) != (n, 4, 4):
            raise ValueError(f"collate_frames: sample {i} key '{key}': expected [{n}, 4, 4], got {list(m.shape)}")
        _check_finite(i, key, m)
        out.append(m.float())
    return torch.stack(out)


def _cameras(samples: Sequence[Mapping[str, Any]]):
    """(images, lidar2img, cam2lidar, depth_maps, image_size) of the batch; each None when absent."""
    has_images = _optional_all(samples, "images")
    imgs, ref = [], None
    if has_images:
        for i, s in enumerate(samples):
            im = _tensor(i, "images", s["images"])
            if im.ndim != 4 or im.shape[1] != 3:
                raise ValueError(
                    f"collate_frames: sample {i} key 'images': expected [N, 3, H, W], got {list(im.shape)}"
                )
            if ref is None:
                ref = tuple(im.shape)
            elif tuple(im.shape) != ref:
                raise ValueError(f"collate_frames: sample {i} key 'images': shape {list(im.shape)} differs from "
                                 f"sample 0 {list(ref)}")
            if im.dtype == torch.uint8:
                im = im.float() / 255.0
            elif not im.is_floating_point():
                raise ValueError(f"collate_frames: sample {i} key 'images': expected float in [0, 1] or uint8, "
                                 f"got {im.dtype}")
            _check_finite(i, "images", im)
            imgs.append(im.float())
            if s.get("lidar2img") is None:
                raise ValueError(f"collate_frames: sample {i} key 'lidar2img': missing (required with images)")
    elif not _optional_all(samples, "lidar2img"):
        return None, None, None, None, None  # no cameras
    first = _tensor(0, "lidar2img", samples[0]["lidar2img"])
    n = ref[0] if has_images else (first.shape[0] if first.ndim else 0)
    # image size: the images' when loaded, else the samples' image_size (calibration only); both must agree
    hw = None if ref is None else tuple(ref[2:])
    for i, s in enumerate(samples):
        if s.get("image_size") is None:
            if ref is None:
                raise ValueError(f"collate_frames: sample {i} key 'image_size': missing (required with lidar2img "
                                 f"when there are no images)")
            continue
        size = tuple(int(v) for v in s["image_size"])
        if len(size) != 2 or min(size) < 1:
            raise ValueError(f"collate_frames: sample {i} key 'image_size': expected (H, W), got {list(size)}")
        if hw is None:
            hw = size
        elif size != hw:
            what = "the images'" if ref is not None else "sample 0's"
            raise ValueError(f"collate_frames: sample {i} key 'image_size': {list(size)} differs from {what} "
                             f"{list(hw)}")
    lidar2img = _stack_matrices(samples, "lidar2img", n)
    cam2lidar = _stack_matrices(samples, "cam2lidar", n) if _optional_all(samples, "cam2lidar") else None
    depth = None
    if _optional_all(samples, "depth_maps"):
        dms = []
        for i, s in enumerate(samples):
            d = _tensor(i, "depth_maps", s["depth_maps"])
            if tuple(d.shape) != (n, *hw):
                raise ValueError(f"collate_frames: sample {i} key 'depth_maps': expected [{n}, {hw[0]}, {hw[1]}], "
                                 f"got {list(d.shape)}")
            _check_finite(i, "depth_maps", d)
            dms.append(d.float())
        depth = torch.stack(dms)
    return (torch.stack(imgs) if has_images else None), lidar2img, cam2lidar, depth, hw


def collate_frames(samples: Sequence[Mapping[str, Any]]) -> SensorBatch:
    """Pack B frames: points concatenated with ``points_batch``, camera tensors stacked.

    Returns:
        SensorBatch with points [P, 3+F] float32, points_batch [P] long, images [B, N, 3, H, W]
        float32 in [0, 1], lidar2img / cam2lidar [B, N, 4, 4] float32, depth_maps [B, N, H, W],
        image_size (H, W) (from the images, else the samples' image_size), point_labels [P] long, boxes list of [M_b, 9] float32, box_labels list of [M_b] long,
        meta list of B dicts with the remaining keys.
    Raises:
        ValueError: one line naming the sample index and key of the first bad input.
    """
    if not isinstance(samples, Sequence) or isinstance(samples, (str, bytes)) or len(samples) == 0:
        raise ValueError(f"collate_frames: samples: expected a non-empty list of dicts, got {type(samples).__name__}")
    for i, s in enumerate(samples):
        if not isinstance(s, Mapping):
            raise ValueError(f"collate_frames: sample {i}: expected a dict, got {type(s).__name__}")
        if s.get("points") is None:
            raise ValueError(f"collate_frames: sample {i} key 'points': missing")

    points, batch_idx, labels = [], [], []
    has_labels = _optional_all(samples, "point_labels")
    width = None
    for i, s in enumerate(samples):
        p = _tensor(i, "points", s["points"])
        if p.ndim != 2 or p.shape[1] < 3 or not p.is_floating_point():
            raise ValueError(f"collate_frames: sample {i} key 'points': expected float [P, 3+F], got {p.dtype} "
                             f"{list(p.shape)}")
        if p.shape[0] == 0:
            raise ValueError(f"collate_frames: sample {i} key 'points': empty point cloud (P = 0)")
        if width is None:
            width = p.shape[1]
        elif p.shape[1] != width:
            raise ValueError(f"collate_frames: sample {i} key 'points': {p.shape[1]} columns, sample 0 has {width}")
        _check_finite(i, "points", p)
        points.append(p.float())
        batch_idx.append(torch.full((p.shape[0],), i, dtype=torch.long))
        if has_labels:
            lab = _tensor(i, "point_labels", s["point_labels"])
            if lab.shape != (p.shape[0],) or lab.is_floating_point():
                raise ValueError(f"collate_frames: sample {i} key 'point_labels': expected integer [{p.shape[0]}], "
                                 f"got {lab.dtype} {list(lab.shape)}")
            labels.append(lab.long())

    images, lidar2img, cam2lidar, depth, image_size = _cameras(samples)
    boxes, box_labels, meta = [], [], []
    for i, s in enumerate(samples):
        if s.get("boxes") is None:
            b, bl = torch.zeros(0, 9), torch.zeros(0, dtype=torch.long)
        else:
            b = _tensor(i, "boxes", s["boxes"])
            if b.ndim != 2 or b.shape[1] != 9:
                raise ValueError(f"collate_frames: sample {i} key 'boxes': expected [M, 9], got {list(b.shape)}")
            _check_finite(i, "boxes", b)
            if s.get("box_labels") is None:
                raise ValueError(f"collate_frames: sample {i} key 'box_labels': missing (required with boxes)")
            bl = _tensor(i, "box_labels", s["box_labels"])
            if bl.shape != (b.shape[0],) or bl.is_floating_point():
                raise ValueError(f"collate_frames: sample {i} key 'box_labels': expected integer [{b.shape[0]}], "
                                 f"got {bl.dtype} {list(bl.shape)}")
        boxes.append(b.float())
        box_labels.append(bl.long())
        meta.append({k: v for k, v in s.items() if k not in BATCH_KEYS})

    return SensorBatch(
        points=torch.cat(points),
        points_batch=torch.cat(batch_idx),
        images=images,
        lidar2img=lidar2img,
        cam2lidar=cam2lidar,
        depth_maps=depth,
        image_size=image_size,
        point_labels=torch.cat(labels) if has_labels else None,
        boxes=boxes,
        box_labels=box_labels,
        meta=meta,
    )
