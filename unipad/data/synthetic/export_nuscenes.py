"""Export the synthetic world as a nuScenes v1.0 data set that nuscenes-devkit 1.2.0 loads.

    python -m unipad.data.synthetic.export_nuscenes --out DIR --train-scenes N --val-scenes M \
        [--frames-per-scene K] [--seed S] [--image-size H W] [--azimuth-steps A] [--version v1.0-mini] [--overwrite]

Layout written under DIR (the devkit's ``dataroot``)::

    <version>/{attribute,calibrated_sensor,category,ego_pose,instance,log,map,sample,
               sample_annotation,sample_data,scene,sensor,visibility,lidarseg}.json
    maps/<map token>.png                              driveable surface, 0.1 m/px (one map per scene)
    samples/LIDAR_TOP/<log>__LIDAR_TOP__<ts>.pcd.bin  float32 [P, 5] x, y, z, intensity, ring (LiDAR frame;
                                                      nuScenes' own columns, the world's columns 0-3 and 5)
    samples/CAM_*/<log>__CAM_*__<ts>.jpg              RGB images (cv2.imwrite)
    lidarseg/<version>/<lidar sample_data token>_lidarseg.bin   uint8 fine category index per point
    export_info.json                                  what was exported (world config, seed, scenes)

Frames. Scene ``i`` of the train split is synthetic scene ``i``, scene ``i`` of the val split is
synthetic scene ``VAL_SCENE_OFFSET + i`` (the ``SyntheticDataModule``'s indices), frame ``k`` is
``world.frame(seed, scene, k)``: the exported frames are exactly the data module's frames. Every
frame is a keyframe (sample) with one LIDAR_TOP and six camera sample_data; there are no sweeps
between keyframes and no radar, so the world must have ``sweeps=1`` (the reader's ``sweeps``
then accumulates earlier keyframes, ``dt`` apart). Timestamps are integer microseconds, ``dt`` apart (2 Hz with the world's default).

Coordinate frames (all rigid, metres; quaternions are nuScenes' (w, x, y, z)):

* LiDAR frame = the world's LiDAR frame (x forward, y left, z up): points and our boxes live here.
* Ego frame: LIDAR_TOP's calibrated_sensor is deliberately NOT the identity, so a reader that skips
  or inverts a transform fails its known-answer tests. The LiDAR sits at
  ``(LIDAR_IN_EGO_X, LIDAR_IN_EGO_Y, world.lidar_height)`` in the ego frame and is yawed by
  ``LIDAR_IN_EGO_YAW_DEG`` about z; the ego origin is therefore on the road surface under the
  LiDAR's front (ego z = 0 in the global frame, as in real nuScenes), ego x ~ driving direction.
  Real nuScenes mounts LIDAR_TOP at about (0.94, 0, 1.84) with a -90 degree yaw; we keep the yaw small
  so that ego x stays the driving direction and CAM_FRONT faces ego +x as in nuScenes.
* Global frame = the scene's world (road) frame shifted by a per-scene offset so its map image
  covers positive coordinates; ``ego_pose = offset @ lidar2world @ inv(lidar2ego)``.
* Cameras: calibrated_sensor = camera -> ego (``lidar2ego @ cam2lidar``), OpenCV axes (x right,
  y down, z forward), ``camera_intrinsic`` the 3x3 K. So ``K @ inv(cam2ego) @ lidar2ego`` is our
  ``lidar2img``.
* Boxes: sample_annotation in the global frame: translation = box centre, size = [w, l, h] (devkit
  order), rotation = the box yaw composed with the LiDAR's global rotation. ``get_sample_data`` on
  LIDAR_TOP returns our LiDAR-frame boxes.

Annotations: one instance per (scene, box_instance_id), annotations linked by prev/next in frame
order, so the devkit's ``box_velocity`` (a finite difference of global centres) reproduces the
world's velocity exactly for objects on straight roads. ``num_lidar_pts`` is the world's count,
``num_radar_pts`` 0 (the devkit's evaluation drops boxes with no points, exactly as real nuScenes).
Attributes follow ``categories.attribute_for`` (moving / parked / standing / with or without rider
by speed; none for cones and barriers). Visibility is an approximate occlusion test: the fraction of
27 points inside the box (a 3x3x3 grid at +-40 % of the size) that some camera sees without a
surface more than the box's half-diagonal in front of it, binned into the four nuScenes levels.

Scene names: ``v1.0-mini`` uses the devkit's ``mini_train`` / ``mini_val`` names in order (at most 8
train and 2 val scenes), so the devkit's ``mini_train`` / ``mini_val`` splits select them;
``v1.0-trainval`` uses the first ``train`` / ``val`` names (700 / 150; needs nuscenes-devkit for the lists).
Every export also writes the custom splits ``<version>/splits.json`` = ``{"synthetic_train": [...],
"synthetic_val": [...]}`` (its own scenes): a trainval export holds only some of the 150 ``val`` scenes, and
LidarSegEval scores a split only when all of its scenes exist, so large pools are read and scored by these.

The export is written to a temporary sibling folder and renamed onto ``out_dir`` at the end, so a
failed export never leaves a half-written data set behind. An existing non-empty ``out_dir`` is
refused unless ``overwrite`` is set, and even then only if it holds an earlier export (its
``export_info.json``).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import sys
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from unipad.data.checks import check_int
from unipad.data.classes import DETECTION_CLASSES
from unipad.data.nuscenes.categories import (
    ATTRIBUTES,
    CATEGORY_DESCRIPTIONS,
    CATEGORY_NAMES,
    DETECTION_CLASS_TO_CATEGORY,
    LIDARSEG16_TO_FINE_INDEX,
    VISIBILITY_LEVELS,
    attribute_for,
)
from unipad.data.points import RING
from unipad.data.synthetic.datamodule import VAL_SCENE_OFFSET
from unipad.data.synthetic.layout import ROAD_HALF_WIDTH
from unipad.data.synthetic.world import SyntheticWorld

SUPPORTED_VERSIONS: tuple[str, ...] = ("v1.0-mini", "v1.0-trainval")
# The devkit's nuscenes.utils.splits.mini_train / mini_val (checked against the devkit by the tests).
MINI_TRAIN_SCENES: tuple[str, ...] = (
    "scene-0061", "scene-0553", "scene-0655", "scene-0757", "scene-0796", "scene-1077", "scene-1094", "scene-1100",
)
MINI_VAL_SCENES: tuple[str, ...] = ("scene-0103", "scene-0916")

LIDAR_CHANNEL = "LIDAR_TOP"
LIDAR_IN_EGO_X = 0.943713  # m, LiDAR position in the ego frame (real nuScenes LIDAR_TOP x)
LIDAR_IN_EGO_Y = 0.0
LIDAR_IN_EGO_YAW_DEG = 1.5  # non-trivial mount yaw (see the module docstring)
MAP_RESOLUTION = 0.1  # m / px (the devkit's MapMask default)
MAP_MARGIN = 20.0  # m around the road's driveable surface
BASE_TIMESTAMP_US = 1_533_151_603_000_000  # first scene's first frame (2018-08-01, microseconds)
SCENE_TIME_GAP_US = 3_600_000_000  # one hour between consecutive scenes
VISIBILITY_GRID = 0.4  # box-grid points at +-40 % of the box size
JPEG_QUALITY = 95
EXPORT_INFO = "export_info.json"
EXPORT_FORMAT = 2  # bump when the files of an export change (part of the cache key); 2: splits.json
# the custom splits (devkit splits.json) of every export: exactly its train and val scenes
CUSTOM_SPLITS = {"train": "synthetic_train", "val": "synthetic_val"}
TABLES: tuple[str, ...] = (
    "attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map", "sample",
    "sample_annotation", "sample_data", "scene", "sensor", "visibility",
)


# ----------------------------------------------------------------------------- small helpers


def quaternion_wxyz(rot: np.ndarray) -> list[float]:
    """Unit quaternion (w, x, y, z) with w >= 0 of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(rot, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q) / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return [float(v) for v in q]


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def lidar_to_ego(lidar_height: float) -> np.ndarray:
    """[4, 4] float64 LIDAR_TOP -> ego transform of the export (see the module docstring)."""
    t = np.eye(4)
    t[:3, :3] = _yaw_matrix(math.radians(LIDAR_IN_EGO_YAW_DEG))
    t[:3, 3] = (LIDAR_IN_EGO_X, LIDAR_IN_EGO_Y, float(lidar_height))
    return t


def scene_names(version: str, train_scenes: int, val_scenes: int) -> tuple[list[str], list[str]]:
    """nuScenes scene names for the train and val scenes of an export (devkit split names)."""
    if version == "v1.0-mini":
        train_names, val_names = MINI_TRAIN_SCENES, MINI_VAL_SCENES
    elif version == "v1.0-trainval":
        try:
            from nuscenes.utils import splits
        except ImportError as err:  # pragma: no cover - the devkit is installed in the dev venv
            raise ValueError("version='v1.0-trainval': needs nuscenes-devkit for the scene lists "
                             "(pip install 'unipad[nuscenes]')") from err
        train_names, val_names = tuple(splits.train), tuple(splits.val)
    else:
        raise ValueError(f"version={version!r}: expected one of {SUPPORTED_VERSIONS}")
    if train_scenes > len(train_names) or val_scenes > len(val_names):
        hint = " (use version='v1.0-trainval' for more scenes)" if version == "v1.0-mini" else ""
        raise ValueError(
            f"train_scenes={train_scenes}, val_scenes={val_scenes}: version {version!r} has at most "
            f"{len(train_names)} train and {len(val_names)} val scenes{hint}"
        )
    return list(train_names[:train_scenes]), list(val_names[:val_scenes])


def box_visibility(boxes: np.ndarray, depth_maps: np.ndarray, intrinsics: np.ndarray,
                   cam2lidar: np.ndarray) -> np.ndarray:
    """Approximate visible fraction of each box in the cameras (occlusion test against depth maps).

    Args:
        boxes: [M, >=7] (x, y, z, l, w, h, yaw, ...) LiDAR frame, metres / radians.
        depth_maps: [N, H, W] camera z-depth in metres (0 = sky).
        intrinsics: [N, 3, 3]; cam2lidar: [N, 4, 4] (OpenCV camera -> LiDAR).
    Returns:
        [M] float64 in [0, 1]: fraction of the box's 27 grid points that some camera sees with no
        surface more than the box's half-diagonal in front of them.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    if len(boxes) == 0:
        return np.zeros(0)
    g = np.array([-VISIBILITY_GRID, 0.0, VISIBILITY_GRID])
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)  # [G, 3]
    local = grid[None] * boxes[:, None, 3:6]  # [M, G, 3]
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    pts = np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1], local[..., 2]],
                   axis=-1) + boxes[:, None, :3]
    slack = 0.5 * np.linalg.norm(boxes[:, 3:6], axis=1)[:, None]  # [M, 1]
    _, H, W = depth_maps.shape
    seen = np.zeros(pts.shape[:2], dtype=bool)
    for cam in range(len(depth_maps)):  # six cameras, each vectorised over all points
        R, t = cam2lidar[cam, :3, :3].astype(np.float64), cam2lidar[cam, :3, 3].astype(np.float64)
        pc = (pts - t) @ R  # camera frame: R^T (p - t)
        z = pc[..., 2]
        front = z > 0.1
        zs = np.where(front, z, 1.0)
        u = intrinsics[cam, 0, 0] * pc[..., 0] / zs + intrinsics[cam, 0, 2]
        v = intrinsics[cam, 1, 1] * pc[..., 1] / zs + intrinsics[cam, 1, 2]
        inside = front & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        col = np.clip(np.floor(u).astype(np.int64), 0, W - 1)
        row = np.clip(np.floor(v).astype(np.int64), 0, H - 1)
        d = depth_maps[cam][row, col]
        seen |= inside & ((d <= 0) | (d >= z - slack))
    return seen.mean(axis=1)


def visibility_token(fraction: np.ndarray) -> np.ndarray:
    """[M] visibility tokens "1".."4" (v0-40, v40-60, v60-80, v80-100) of visible fractions."""
    level = 1 + np.searchsorted(np.array([0.4, 0.6, 0.8]), np.asarray(fraction), side="right")
    return level.astype(str)


# ----------------------------------------------------------------------------- writer


class _Writer:
    """Accumulates the tables of one export and writes its blobs under ``root``."""

    def __init__(self, root: Path, version: str, world: SyntheticWorld, seed: int) -> None:
        self.root = root
        self.version = version
        self.world = world
        self.seed = seed
        self.salt = f"{world.config_hash()}/{seed}/{version}"
        self.tables: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES}
        self.lidarseg: list[dict[str, Any]] = []
        self.scene_info: list[dict[str, Any]] = []
        self.lidar2ego = lidar_to_ego(world.lidar_height)
        self.channels = (LIDAR_CHANNEL, *world.camera_names)
        for sub in ("maps", f"lidarseg/{version}", *(f"samples/{ch}" for ch in self.channels)):
            (root / sub).mkdir(parents=True, exist_ok=True)

        # static vocabularies
        self.category_token = {name: self.token("category", name) for name in CATEGORY_NAMES}
        self.tables["category"] = [
            {"token": self.category_token[n], "name": n, "description": CATEGORY_DESCRIPTIONS[n], "index": i}
            for i, n in enumerate(CATEGORY_NAMES)
        ]
        self.attribute_token = {name: self.token("attribute", name) for name, _ in ATTRIBUTES}
        self.tables["attribute"] = [{"token": self.attribute_token[n], "name": n, "description": d}
                                    for n, d in ATTRIBUTES]
        self.tables["visibility"] = [{"token": t, "level": lv, "description": d} for t, lv, d in VISIBILITY_LEVELS]
        self.sensor_token = {ch: self.token("sensor", ch) for ch in self.channels}
        self.tables["sensor"] = [{"token": self.sensor_token[ch], "channel": ch,
                                  "modality": "lidar" if ch == LIDAR_CHANNEL else "camera"} for ch in self.channels]

    def token(self, *key: Any) -> str:
        """Deterministic 32-hex token of a key (same export inputs -> same tokens)."""
        return hashlib.md5("/".join([self.salt, *map(str, key)]).encode()).hexdigest()

    # -- per scene ------------------------------------------------------------

    def _map(self, scene_index: int, log_token: str) -> np.ndarray:
        """Write the scene's driveable-surface map; return the world -> global translation [3]."""
        road = self.world.layout(self.seed, scene_index).road
        s = np.linspace(0.0, road.length, max(2, int(math.ceil(road.length)) + 1))
        left = road.point(s, np.full_like(s, ROAD_HALF_WIDTH))
        right = road.point(s, np.full_like(s, -ROAD_HALF_WIDTH))
        lo = np.minimum(left.min(0), right.min(0))
        hi = np.maximum(left.max(0), right.max(0))
        offset = np.array([MAP_MARGIN - lo[0], MAP_MARGIN - lo[1], 0.0])
        width = int(math.ceil((hi[0] - lo[0] + 2 * MAP_MARGIN) / MAP_RESOLUTION))
        height = int(math.ceil((hi[1] - lo[1] + 2 * MAP_MARGIN) / MAP_RESOLUTION))
        mask = np.zeros((height, width), dtype=np.uint8)
        # global (x, y) -> pixel (x / res, H - y / res), the devkit's MapMask convention
        poly = np.concatenate([left, right[::-1]]) + offset[:2]
        px = np.stack([poly[:, 0] / MAP_RESOLUTION, height - poly[:, 1] / MAP_RESOLUTION], axis=1)
        cv2.fillPoly(mask, [np.round(px).astype(np.int32)], 255)
        token = self.token("map", scene_index)
        filename = f"maps/{token}.png"
        if not cv2.imwrite(str(self.root / filename), mask):
            raise OSError(f"could not write {self.root / filename}")
        self.tables["map"].append({"token": token, "log_tokens": [log_token], "category": "semantic_prior",
                                   "filename": filename})
        return offset

    def add_scene(self, scene_index: int, name: str, split: str, ordinal: int, frames: int) -> None:
        world, seed = self.world, self.seed
        logfile = world.scene_name(seed, scene_index)
        log_token = self.token("log", scene_index)
        scene_token = self.token("scene", scene_index)
        self.tables["log"].append({"token": log_token, "logfile": logfile, "vehicle": "synthetic-ego",
                                   "date_captured": "2018-08-01", "location": "synthetic-world"})
        offset = self._map(scene_index, log_token)
        world2global = np.eye(4)
        world2global[:3, 3] = offset

        # calibrations (constant per scene, like real nuScenes per log)
        rig = world.rig
        cam2ego = self.lidar2ego @ rig.cam2lidar  # [N, 4, 4]
        calib_token: dict[str, str] = {}
        for i, ch in enumerate(self.channels):
            calib_token[ch] = self.token("calibrated_sensor", scene_index, ch)
            if ch == LIDAR_CHANNEL:
                T, K = self.lidar2ego, []
            else:
                T, K = cam2ego[i - 1], rig.intrinsics[i - 1].tolist()
            self.tables["calibrated_sensor"].append({
                "token": calib_token[ch], "sensor_token": self.sensor_token[ch],
                "translation": [float(v) for v in T[:3, 3]], "rotation": quaternion_wxyz(T[:3, :3]),
                "camera_intrinsic": K,
            })

        ego2lidar = np.linalg.inv(self.lidar2ego)
        H, W = world.image_size
        sample_tokens = [self.token("sample", scene_index, k) for k in range(frames)]
        sd_tokens = {ch: [self.token("sample_data", scene_index, ch, k) for k in range(frames)]
                     for ch in self.channels}
        tracks: dict[int, list[dict[str, Any]]] = {}  # instance id -> its annotations in frame order
        track_class: dict[int, int] = {}
        base_us = BASE_TIMESTAMP_US + ordinal * SCENE_TIME_GAP_US
        for k in range(frames):
            f = world.frame(seed, scene_index, k)
            ts = base_us + int(round(f["timestamp"] * 1e6))
            lidar2global = world2global @ f["lidar2world"]
            ego2global = lidar2global @ ego2lidar
            ego_t = [float(v) for v in ego2global[:3, 3]]
            ego_q = quaternion_wxyz(ego2global[:3, :3])
            self.tables["sample"].append({
                "token": sample_tokens[k], "timestamp": ts, "scene_token": scene_token,
                "prev": sample_tokens[k - 1] if k > 0 else "", "next": sample_tokens[k + 1] if k + 1 < frames else "",
            })
            for i, ch in enumerate(self.channels):
                sd = sd_tokens[ch][k]
                ext = "pcd.bin" if ch == LIDAR_CHANNEL else "jpg"
                filename = f"samples/{ch}/{logfile}__{ch}__{ts}.{ext}"
                if ch == LIDAR_CHANNEL:  # nuScenes' file layout: x, y, z, intensity, ring
                    rows = np.ascontiguousarray(f["points"][:, [0, 1, 2, 3, RING]], dtype=np.float32)
                    rows.tofile(self.root / filename)
                    fine = np.asarray(LIDARSEG16_TO_FINE_INDEX, dtype=np.uint8)[f["point_labels"]]
                    seg_name = f"lidarseg/{self.version}/{sd}_lidarseg.bin"
                    fine.tofile(self.root / seg_name)
                    self.lidarseg.append({"token": sd, "sample_data_token": sd, "filename": seg_name})
                else:
                    bgr = np.ascontiguousarray(f["images"][i - 1].transpose(1, 2, 0)[..., ::-1])
                    if not cv2.imwrite(str(self.root / filename), bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
                        raise OSError(f"could not write {self.root / filename}")
                # real nuScenes: every sample_data has its own ego pose with the same token
                self.tables["ego_pose"].append({"token": sd, "timestamp": ts, "rotation": ego_q,
                                                "translation": ego_t})
                self.tables["sample_data"].append({
                    "token": sd, "sample_token": sample_tokens[k], "ego_pose_token": sd,
                    "calibrated_sensor_token": calib_token[ch], "timestamp": ts,
                    "fileformat": "pcd" if ch == LIDAR_CHANNEL else "jpg", "is_key_frame": True,
                    "height": 0 if ch == LIDAR_CHANNEL else H, "width": 0 if ch == LIDAR_CHANNEL else W,
                    "filename": filename, "prev": sd_tokens[ch][k - 1] if k > 0 else "",
                    "next": sd_tokens[ch][k + 1] if k + 1 < frames else "",
                })
            self._annotations(f, sample_tokens[k], lidar2global, scene_index, tracks, track_class)

        # link each instance's annotations and write the instance rows
        for inst_id, anns in tracks.items():
            for a, b in zip(anns[:-1], anns[1:]):
                a["next"], b["prev"] = b["token"], a["token"]
            cat = DETECTION_CLASS_TO_CATEGORY[DETECTION_CLASSES[track_class[inst_id]]]
            self.tables["instance"].append({
                "token": self.token("instance", scene_index, inst_id), "category_token": self.category_token[cat],
                "nbr_annotations": len(anns), "first_annotation_token": anns[0]["token"],
                "last_annotation_token": anns[-1]["token"],
            })
        self.tables["scene"].append({
            "token": scene_token, "log_token": log_token, "nbr_samples": frames,
            "first_sample_token": sample_tokens[0], "last_sample_token": sample_tokens[-1], "name": name,
            "description": f"synthetic {logfile} ({split}; seed {seed}, scene index {scene_index})",
        })
        self.scene_info.append({"name": name, "split": split, "scene_index": scene_index, "synthetic_name": logfile,
                                "frames": frames, "world_to_global_translation": [float(v) for v in offset]})

    def _annotations(self, f: dict[str, Any], sample_token: str, lidar2global: np.ndarray, scene_index: int,
                     tracks: dict[int, list[dict[str, Any]]], track_class: dict[int, int]) -> None:
        """Append one frame's boxes (in box order) as global-frame sample_annotation rows."""
        boxes = np.asarray(f["boxes"], dtype=np.float64)
        if len(boxes) == 0:
            return
        R, t = lidar2global[:3, :3], lidar2global[:3, 3]
        centres = boxes[:, :3] @ R.T + t
        vis = visibility_token(box_visibility(boxes, f["depth_maps"], f["intrinsics"], f["cam2lidar"]))
        speed = np.hypot(boxes[:, 7], boxes[:, 8])
        for j in range(len(boxes)):  # annotation rows are Python dicts: one per box is unavoidable here
            inst = int(f["box_instance_ids"][j])
            cls = int(f["box_labels"][j])
            attr = attribute_for(DETECTION_CLASSES[cls], float(speed[j]))
            tok = self.token("sample_annotation", scene_index, inst, f["frame"])
            row = {
                "token": tok, "sample_token": sample_token, "instance_token": self.token("instance", scene_index, inst),
                "visibility_token": str(vis[j]),
                "attribute_tokens": [self.attribute_token[attr]] if attr else [],
                "translation": [float(v) for v in centres[j]],
                "size": [float(boxes[j, 4]), float(boxes[j, 3]), float(boxes[j, 5])],  # w, l, h
                "rotation": quaternion_wxyz(R @ _yaw_matrix(float(boxes[j, 6]))),
                "prev": "", "next": "",
                "num_lidar_pts": int(f["num_lidar_pts"][j]), "num_radar_pts": 0,
            }
            self.tables["sample_annotation"].append(row)
            tracks.setdefault(inst, []).append(row)
            track_class[inst] = cls

    # -- output ---------------------------------------------------------------

    def finish(self, info: dict[str, Any]) -> None:
        table_dir = self.root / self.version
        table_dir.mkdir(parents=True, exist_ok=True)
        for name, rows in {**self.tables, "lidarseg": self.lidarseg}.items():
            with open(table_dir / f"{name}.json", "w") as fh:
                json.dump(rows, fh, indent=1)
        splits = {CUSTOM_SPLITS[k]: [sc["name"] for sc in self.scene_info if sc["split"] == k] for k in CUSTOM_SPLITS}
        with open(table_dir / "splits.json", "w") as fh:
            json.dump(splits, fh, indent=1)
        with open(self.root / EXPORT_INFO, "w") as fh:
            json.dump({**info, "scenes": self.scene_info,
                       "lidar2ego": self.lidar2ego.tolist()}, fh, indent=1)


# ----------------------------------------------------------------------------- public API


def _prepare_target(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir={str(out)!r}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise ValueError(f"out_dir={str(out)!r}: exists and is not empty; pass overwrite=True (--overwrite)")
        if not (out / EXPORT_INFO).is_file():
            raise ValueError(f"out_dir={str(out)!r}: refusing to overwrite a folder that holds no earlier export "
                             f"(no {EXPORT_INFO})")


def export_nuscenes(
    out_dir: str | Path,
    world: SyntheticWorld,
    seed: int = 0,
    train_scenes: int = 2,
    val_scenes: int = 1,
    frames_per_scene: int = 3,
    version: str = "v1.0-mini",
    overwrite: bool = False,
) -> Path:
    """Write the synthetic world as a nuScenes data set (see the module docstring for the layout).

    Args:
        out_dir: data root to create (the devkit's ``dataroot``).
        world: the generator (its config fixes sensors, image size, ...).
        seed: world seed.
        train_scenes: train scenes (synthetic scenes 0..train_scenes-1), named after the version's train split.
        val_scenes: val scenes (synthetic scenes VAL_SCENE_OFFSET + 0..val_scenes-1), named after its val split.
        frames_per_scene: samples (keyframes) per scene.
        version: "v1.0-mini" (<= 8 train, <= 2 val scenes) or "v1.0-trainval" (<= 700 / 150).
        overwrite: replace an earlier export at ``out_dir``.
    Returns:
        The data root (absolute path).
    """
    if not isinstance(world, SyntheticWorld):
        raise ValueError(f"world: expected a SyntheticWorld, got {type(world).__name__}")
    if world.sweeps != 1:
        raise ValueError(f"world.sweeps={world.sweeps}: the nuScenes export writes keyframes only; set world.sweeps=1 "
                         f"(the reader's data.sweeps accumulates earlier keyframes)")
    seed = check_int("seed", seed, 0)
    train_scenes = check_int("train_scenes", train_scenes, 0)
    val_scenes = check_int("val_scenes", val_scenes, 0)
    frames_per_scene = check_int("frames_per_scene", frames_per_scene, 1)
    if train_scenes + val_scenes == 0:
        raise ValueError("train_scenes=0, val_scenes=0: expected at least one scene")
    if not isinstance(version, str):
        raise ValueError(f"version={version!r}: expected one of {SUPPORTED_VERSIONS}")
    train_names, val_names = scene_names(version, train_scenes, val_scenes)
    out = Path(out_dir).expanduser().absolute()
    _prepare_target(out, bool(overwrite))

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        writer = _Writer(tmp, version, world, seed)
        jobs = [(i, n, "train") for i, n in enumerate(train_names)]
        jobs += [(VAL_SCENE_OFFSET + i, n, "val") for i, n in enumerate(val_names)]
        for ordinal, (scene_index, name, split) in enumerate(jobs):
            writer.add_scene(scene_index, name, split, ordinal, frames_per_scene)
        writer.finish({
            "generator": "unipad.data.synthetic.export_nuscenes", "version": version, "seed": seed,
            "frames_per_scene": frames_per_scene, "train_scenes": train_scenes, "val_scenes": val_scenes,
            "val_scene_offset": VAL_SCENE_OFFSET, "world_config": world.config(),
            "world_config_hash": world.config_hash(),
        })
        # swap the finished export in (an old one is moved aside first, then deleted)
        old = None
        if out.is_dir():
            if any(out.iterdir()):
                old = out.parent / f".{out.name}.old-{os.getpid()}"
                os.rename(out, old)
            else:
                out.rmdir()
        os.rename(tmp, out)
        if old is not None:
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m unipad.data.synthetic.export_nuscenes",
                                description="Export the synthetic world as a nuScenes v1.0 data set.")
    p.add_argument("--out", required=True, help="data root to create")
    p.add_argument("--train-scenes", type=int, default=2)
    p.add_argument("--val-scenes", type=int, default=1)
    p.add_argument("--frames-per-scene", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"), default=None,
                   help="camera image size (default: the world's)")
    p.add_argument("--azimuth-steps", type=int, default=None, help="LiDAR azimuth steps (default: the world's)")
    p.add_argument("--version", default="v1.0-mini", choices=SUPPORTED_VERSIONS)
    p.add_argument("--overwrite", action="store_true", help="replace an earlier export at --out")
    args = p.parse_args(argv)
    kwargs: dict[str, Any] = {}
    if args.image_size is not None:
        kwargs["image_size"] = tuple(args.image_size)
    if args.azimuth_steps is not None:
        kwargs["lidar_azimuth_steps"] = args.azimuth_steps
    try:
        world = SyntheticWorld(**kwargs)
        root = export_nuscenes(args.out, world, seed=args.seed, train_scenes=args.train_scenes,
                               val_scenes=args.val_scenes, frames_per_scene=args.frames_per_scene,
                               version=args.version, overwrite=args.overwrite)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    n = (args.train_scenes + args.val_scenes) * args.frames_per_scene
    print(f"wrote {args.version} with {args.train_scenes} train + {args.val_scenes} val scenes ({n} samples) to {root}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["export_nuscenes", "main", "scene_names", "lidar_to_ego", "quaternion_wxyz", "box_visibility",
           "visibility_token", "SUPPORTED_VERSIONS", "CUSTOM_SPLITS", "MINI_TRAIN_SCENES", "MINI_VAL_SCENES",
           "LIDAR_CHANNEL", "LIDAR_IN_EGO_X", "LIDAR_IN_EGO_Y", "LIDAR_IN_EGO_YAW_DEG", "MAP_RESOLUTION", "EXPORT_INFO"]
