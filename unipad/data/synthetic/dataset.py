"""Torch ``Dataset`` over synthetic frames, with an optional on-disk cache.

Index i maps to (scene = scenes[i // frames_per_scene], frame = i % frames_per_scene).
Generation is a pure function of (world config, seed, scene, frame), so the dataset is
safe with any number of DataLoader workers and any shuffling. The cache holds the generated
frames; the per-sample ``transform`` (e.g. the point-range filter) runs after it, on every read.

Every cached frame is checked when it is read, before any transform (``frame_problem``: the keys of
its mode, each array's shape and dtype, finite points / boxes / calibrations, at least one point, the
scene and frame it claims): a truncated, damaged or wrong file is re-rendered and rewritten, with one
warning naming the file. Writes are atomic (``unipad.artifacts.checkpoint.atomic_path``: temp file named after
the writing process, renamed into place, with the umask's mode), so any number of processes (DataLoader
workers, two ``prepare_data.py``) may fill one cache: each file is one writer's whole frame.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import zipfile
from typing import Any, Callable, Sequence

import numpy as np
import torch

from unipad.artifacts.checkpoint import atomic_path
from unipad.data.sample import to_torch
from unipad.data.synthetic.world import SyntheticWorld
from unipad.errors import reason

log = logging.getLogger("unipad")

CACHE_FORMAT = 2  # 2: image_size key; calibration-only frames (load_images=False) keyed apart
_STR_KEYS = ("scene",)
_LIST_KEYS = ("cam_names",)
_TUPLE_KEYS = ("image_size",)
_FLOAT_KEYS = ("timestamp",)
_INT_KEYS = ("scene_index", "frame", "seed")
# array key -> (dtype, shape; P points, M boxes, N cameras, H x W image), checked on every cached read
_ARRAYS: dict[str, tuple[type, tuple[str | int, ...]]] = {
    "points": (np.float32, ("P", 6)), "point_labels": (np.int64, ("P",)), "point_instances": (np.int64, ("P",)),
    "boxes": (np.float32, ("M", 9)), "box_labels": (np.int64, ("M",)), "box_instance_ids": (np.int64, ("M",)),
    "num_lidar_pts": (np.int64, ("M",)), "lidar2world": (np.float64, (4, 4)),
    "intrinsics": (np.float32, ("N", 3, 3)), "cam2lidar": (np.float32, ("N", 4, 4)),
    "lidar2img": (np.float32, ("N", 4, 4)),
}
_IMAGE_ARRAYS = {"images": (np.uint8, ("N", 3, "H", "W")), "depth_maps": (np.float32, ("N", "H", "W"))}
_SEMANTIC_ARRAYS = {"semantic_maps": (np.uint8, ("N", "H", "W"))}
_FINITE = ("points", "boxes", "lidar2world", "intrinsics", "cam2lidar", "lidar2img", "depth_maps")


class SyntheticDataset(torch.utils.data.Dataset):
    """Frames of ``world`` for the given scenes.

    Args:
        world: the generator.
        seed: world seed (layouts are a function of (seed, scene)).
        scenes: scene indices (distinct, non-negative).
        frames_per_scene: consecutive frames 0..frames_per_scene-1 of each scene.
        cache_dir: folder for one ``.npz`` per frame (None = no cache). File names hold a
            hash of the world config, seed, scene, frame and ``load_images``, so a config change
            never reads stale data; files are written atomically (temp file + ``os.replace``).
        load_images: render the cameras (False = calibrations only: no images, no depth maps,
            and no camera raycasting).
        transform: ``(sample, rng) -> sample`` on the numpy frame after loading (rng = None: the
            synthetic data has no random augmentation), e.g. ``transforms.PointRangeFilter``.
        load_semantics: also render per-pixel classes (``semantic_maps`` [6, H, W] uint8, 0 = sky; needs
            ``load_images``); such frames are cached under their own key.

    ``__getitem__`` returns torch tensors: points [P, 6] float32 (``unipad.data.points`` layout),
    point_labels [P] long, point_instances [P] long, images [6, 3, H, W] float32 in [0, 1],
    depth_maps [6, H, W] (both absent with ``load_images=False``), intrinsics [6, 3, 3],
    cam2lidar / lidar2img [6, 4, 4] float32, boxes [M, 9] float32, box_labels /
    box_instance_ids / num_lidar_pts [M] long, lidar2world [4, 4] float64, and image_size
    ((H, W) tuple), timestamp (float s), scene (str), scene_index / frame / seed (int),
    cam_names (list).
    """

    def __init__(
        self,
        world: SyntheticWorld,
        seed: int,
        scenes: Sequence[int],
        frames_per_scene: int,
        cache_dir: str | None = None,
        load_images: bool = True,
        transform: Callable[..., dict[str, Any]] | None = None,
        load_semantics: bool = False,
    ) -> None:
        if not hasattr(world, "frame") or not hasattr(world, "config"):
            raise ValueError(f"world: expected a SyntheticWorld, got {type(world).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed={seed!r}: expected a non-negative integer")
        scenes = list(scenes)
        if not scenes:
            raise ValueError("scenes=[]: expected at least one scene index")
        for s in scenes:
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
                raise ValueError(f"scenes: entry {s!r} is not a non-negative integer")
        if len(set(scenes)) != len(scenes):
            raise ValueError(f"scenes={scenes}: expected distinct scene indices")
        if isinstance(frames_per_scene, bool) or not isinstance(frames_per_scene, (int, np.integer)) \
                or frames_per_scene < 1:
            raise ValueError(f"frames_per_scene={frames_per_scene!r}: expected a positive integer")
        self.world = world
        self.seed = int(seed)
        self.scenes = [int(s) for s in scenes]
        self.frames_per_scene = int(frames_per_scene)
        self.cache_dir = None if cache_dir is None else str(cache_dir)
        self.load_images = bool(load_images)
        self.load_semantics = bool(load_semantics)
        if self.load_semantics and not self.load_images:
            raise ValueError("load_semantics=true needs load_images=true (the classes come from the camera rays)")
        if transform is not None and not callable(transform):
            raise ValueError(f"transform: expected a callable (sample, rng) -> sample, got {type(transform).__name__}")
        self.transform = transform
        self._config_json = json.dumps(world.config(), sort_keys=True)

    def __len__(self) -> int:
        return len(self.scenes) * self.frames_per_scene

    def locate(self, index: int) -> tuple[int, int]:
        """(scene, frame) of dataset index ``index``."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"index={index}: dataset has {len(self)} frames")
        index %= len(self)
        return self.scenes[index // self.frames_per_scene], index % self.frames_per_scene

    # -- cache ----------------------------------------------------------------

    def cache_key(self, scene: int, frame: int) -> str:
        key = {"world": self._config_json, "seed": self.seed, "scene": scene, "frame": frame,
               "images": self.load_images, "format": CACHE_FORMAT}
        if self.load_semantics:  # only then: the keys of frames without classes stay as they were
            key["semantics"] = True
        blob = json.dumps(key, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:24]

    def cache_path(self, scene: int, frame: int) -> str | None:
        if self.cache_dir is None:
            return None
        mode = ("-sem" if self.load_semantics else "") if self.load_images else "-calib"
        name = f"{self.world.scene_name(self.seed, scene)}-f{frame:04d}{mode}-{self.cache_key(scene, frame)}.npz"
        return os.path.join(self.cache_dir, name)

    @staticmethod
    def _write(path: str, frame: dict[str, Any]) -> None:
        """Write ``frame`` atomically (a ValueError naming the folder when it cannot be written)."""
        arrays = {k: np.asarray(v) for k, v in frame.items()}
        try:
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(fh, **arrays)
        except OSError as e:
            raise ValueError(f"data.cache_dir={os.path.dirname(path)}: cannot write the frame cache "
                             f"({reason(e)}); expected a writable folder (or data.cache_dir=null)") from None

    @staticmethod
    def _read(path: str) -> dict[str, Any]:
        with np.load(path, allow_pickle=False) as z:
            out: dict[str, Any] = {k: z[k] for k in z.files}
        for k in _STR_KEYS:
            out[k] = str(out[k])
        for k in _LIST_KEYS:
            if k in out:
                out[k] = [str(v) for v in out[k]]
        for k in _TUPLE_KEYS:
            if k in out:
                out[k] = tuple(int(v) for v in out[k])
        for k in _FLOAT_KEYS:
            out[k] = float(out[k])
        for k in _INT_KEYS:
            out[k] = int(out[k])
        return out

    def frame_problem(self, frame: dict[str, Any], scene: int, index_in_scene: int) -> str | None:
        """What is wrong with a frame read from the cache (one phrase), or None when it is the frame of
        (``scene``, ``index_in_scene``) in this dataset's mode, with every array of the right shape and dtype."""
        spec = dict(_ARRAYS)
        if self.load_images:
            spec.update(_IMAGE_ARRAYS)
        if self.load_semantics:
            spec.update(_SEMANTIC_ARRAYS)
        missing = [k for k in (*spec, *_STR_KEYS, *_LIST_KEYS, *_TUPLE_KEYS, *_FLOAT_KEYS, *_INT_KEYS)
                   if k not in frame]
        if missing:
            return f"missing keys {missing}"
        h, w = self.world.image_size
        rows = {k: frame[k].shape[0] if isinstance(frame[k], np.ndarray) and frame[k].ndim else -1
                for k in ("points", "boxes")}  # -1: not an array of rows (refused below)
        sizes = {"P": rows["points"], "M": rows["boxes"], "N": len(self.world.camera_names), "H": h, "W": w}
        for key, (dtype, shape) in spec.items():
            a = frame[key]
            want = tuple(sizes.get(d, d) for d in shape)
            if not isinstance(a, np.ndarray) or a.dtype != dtype or a.shape != want:
                got = f"{a.dtype} {list(a.shape)}" if isinstance(a, np.ndarray) else type(a).__name__
                return f"'{key}' is {got}, expected {np.dtype(dtype)} {list(want)}"
        if sizes["P"] == 0:
            return "no LiDAR point (empty 'points')"
        bad = [k for k in _FINITE if k in spec and not np.all(np.isfinite(frame[k]))]
        if bad:
            return f"NaN or Inf in {bad}"
        if (frame["scene_index"], frame["frame"], frame["seed"]) != (scene, index_in_scene, self.seed):
            return (f"holds scene {frame['scene_index']} frame {frame['frame']} seed {frame['seed']}, expected "
                    f"scene {scene} frame {index_in_scene} seed {self.seed}")
        return None

    def _cached(self, path: str, scene: int, frame: int) -> tuple[dict[str, Any] | None, str | None]:
        """(frame, None) of a valid cache file, or (None, problem) of a damaged one."""
        try:
            out = self._read(path)
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as e:
            return None, f"unreadable ({reason(e)})"
        problem = self.frame_problem(out, scene, frame)
        return (None, problem) if problem else (out, None)

    def _load(self, index: int) -> tuple[dict[str, Any], str]:
        """(frame, how): how = "cached" (read and valid), "generated" (no file, or no cache) or "repaired"."""
        scene, frame = self.locate(index)
        path = self.cache_path(scene, frame)
        how = "generated"
        if path is not None and os.path.exists(path):
            out, problem = self._cached(path, scene, frame)
            if out is not None:
                return out, "cached"
            log.warning("synthetic frame cache: %s: %s; re-rendering it", path, problem)
            how = "repaired"
        out = self.world.frame(self.seed, scene, frame, images=self.load_images, semantics=self.load_semantics)
        if path is not None:
            self._write(path, out)
        return out, how

    def load_frame(self, index: int) -> dict[str, Any]:
        """The numpy frame dict of ``index`` (from the cache when present and valid, else rendered and written),
        before ``transform``."""
        return self._load(index)[0]

    def ensure_cached(self, index: int) -> str:
        """Make the cache hold a valid file for ``index``: "cached" (it did), "generated" or "repaired"."""
        return self._load(index)[1]

    # -- torch ----------------------------------------------------------------

    def __getitem__(self, index: int) -> dict[str, Any]:
        frame = self.load_frame(index)
        if self.transform is not None:
            frame = self.transform(frame, None)
            if len(frame["points"]) == 0:
                scene, k = self.locate(index)
                raise ValueError(f"{self.cache_path(scene, k) or 'synthetic frame'}: scene {frame['scene']} frame {k}: "
                                 "no LiDAR point left after the transforms (point range); expected points inside "
                                 "the volume")
        return to_torch(frame)
