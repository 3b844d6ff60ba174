"""Torch ``Dataset`` over synthetic frames, with an optional on-disk cache.

Index i maps to (scene = scenes[i // frames_per_scene], frame = i % frames_per_scene).
Generation is a pure function of (world config, seed, scene, frame), so the dataset is
safe with any number of DataLoader workers and any shuffling. The cache holds the generated
frames; the per-sample ``transform`` (e.g. the point-range filter) runs after it, on every read.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from typing import Any, Callable, Sequence

import numpy as np
import torch

from unipad.data.sample import to_torch
from unipad.data.synthetic.world import SyntheticWorld

CACHE_FORMAT = 2  # 2: image_size key; calibration-only frames (load_images=False) keyed apart
_STR_KEYS = ("scene",)
_LIST_KEYS = ("cam_names",)
_TUPLE_KEYS = ("image_size",)
_FLOAT_KEYS = ("timestamp",)
_INT_KEYS = ("scene_index", "frame", "seed")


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
        arrays = {k: np.asarray(v) for k, v in frame.items()}
        folder = os.path.dirname(path)
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **arrays)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise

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

    def load_frame(self, index: int) -> dict[str, Any]:
        """The numpy frame dict of ``index`` (from the cache when present and readable), before ``transform``."""
        scene, frame = self.locate(index)
        path = self.cache_path(scene, frame)
        if path is not None and os.path.exists(path):
            try:
                return self._read(path)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
                pass  # unreadable file: regenerate and overwrite it
        out = self.world.frame(self.seed, scene, frame, images=self.load_images, semantics=self.load_semantics)
        if path is not None:
            self._write(path, out)
        return out

    # -- torch ----------------------------------------------------------------

    def __getitem__(self, index: int) -> dict[str, Any]:
        frame = self.load_frame(index)
        if self.transform is not None:
            frame = self.transform(frame, None)
        return to_torch(frame)
