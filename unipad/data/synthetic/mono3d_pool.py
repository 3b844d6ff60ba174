"""Single camera images with the 3D boxes of their frame, for the FCOS3D-style 2D stage (``pretext2d=mono3d``).

Like the image pool (``image_pool.py``), drawn from its own world seed (``MONO3D_POOL_SEED`` = 1001, apart from the
3D runs' seeds 0..999 and from the other 2D stages' pool, 1000). Index i is (frame i // N, camera i % N). Each item
carries its frame's boxes in the LiDAR frame and the calibration of its camera; the head projects them
(``unipad.heads.mono3d_pretext.camera_objects``). No per-pixel classes are rendered.
"""
from __future__ import annotations

from typing import Any

import torch
from torch.utils.data import default_collate

from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.image_pool import ImagePoolDataModule, ImagePoolDataset

MONO3D_POOL_SEED = 1001
LIST_KEYS = ("boxes", "box_labels")  # a different number of boxes per item: collated as lists


class Mono3DPoolDataset(ImagePoolDataset):
    """One camera image per item.

    Items: ``image`` [3, H, W] float32 in [0, 1], ``boxes`` [M, 9] float32 (the frame's, LiDAR frame: x, y, z, l,
    w, h, yaw, vx, vy), ``box_labels`` [M] int64 0..9, ``lidar2img`` / ``cam2lidar`` [4, 4] float32 of this
    camera, ``camera`` int.
    """

    needs = "load_images"

    def item(self, frame: dict[str, Any], cam: int) -> dict[str, Any]:
        return {"boxes": torch.from_numpy(frame["boxes"]), "box_labels": torch.from_numpy(frame["box_labels"]),
                "lidar2img": torch.from_numpy(frame["lidar2img"][cam]),
                "cam2lidar": torch.from_numpy(frame["cam2lidar"][cam])}


def collate_mono3d(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack every key but ``LIST_KEYS`` (lists of B tensors)."""
    out = default_collate([{k: v for k, v in it.items() if k not in LIST_KEYS} for it in items])
    out.update({k: [it[k] for it in items] for k in LIST_KEYS})
    return out


class Mono3DPoolDataModule(ImagePoolDataModule):
    """``ImagePoolDataModule`` over ``Mono3DPoolDataset`` (same arguments; ``seed`` default ``MONO3D_POOL_SEED``)."""

    def __init__(self, *args: Any, seed: int = MONO3D_POOL_SEED, **kwargs: Any) -> None:
        super().__init__(*args, seed=seed, **kwargs)

    def _pool(self, scenes: list[int], frames: int) -> Mono3DPoolDataset:
        return Mono3DPoolDataset(SyntheticDataset(self.world, self.seed, scenes, frames, self.cache_dir,
                                                  load_images=True))

    def _common(self) -> dict[str, Any]:
        return {**super()._common(), "collate_fn": collate_mono3d}


__all__ = ["MONO3D_POOL_SEED", "Mono3DPoolDataModule", "Mono3DPoolDataset", "collate_mono3d"]
