"""Single camera images of the synthetic world, for the 2D pre-training stages (SparK masked image modelling, the
supervised per-pixel stand-in) that initialise the camera backbone.

The pool is drawn from its own world seed (``seed``, default 1000): the 2D stages stand in for ImageNet, so their
images must come from scenes that no 3D pre-training, fine-tune or study scores (those use seeds 0..999). Index i is
(frame i // N, camera i % N) of the underlying :class:`SyntheticDataset` frames (cached like every synthetic frame,
with their per-pixel classes).
"""
from __future__ import annotations

from typing import Any

import lightning.pytorch as pl
import torch
from torch.utils.data import DataLoader, Dataset, default_collate

from unipad.data.checks import check_int
from unipad.data.samplers import ResumableDataLoader
from unipad.data.synthetic.datamodule import VAL_SCENE_OFFSET
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.world import SyntheticWorld

POOL_SEED = 1000  # the default pool world seed: 3D runs and studies use seeds below it


class ImagePoolDataset(Dataset):
    """One camera image per item.

    Args:
        frames: synthetic frames rendered with ``load_semantics=True``.

    Items: ``image`` [3, H, W] float32 in [0, 1], ``semantic`` [H, W] int64 (lidarseg class 1..16, 0 = sky),
    ``depth`` [H, W] float32 camera z in metres (0 = sky), ``camera`` int.
    """

    needs = "load_semantics"  # the SyntheticDataset flag the items read (a subclass names its own)

    def __init__(self, frames: SyntheticDataset) -> None:
        if not getattr(frames, self.needs):
            raise ValueError(f"{type(self).__name__}: the frames must be rendered with {self.needs}=True")
        self.frames = frames
        self.cameras = len(frames.world.camera_names)

    def __len__(self) -> int:
        return len(self.frames) * self.cameras

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"index={index}: the pool has {len(self)} images")
        frame = self.frames.load_frame(index // self.cameras)
        cam = index % self.cameras
        return {"image": torch.from_numpy(frame["images"][cam]).float().div_(255.0), **self.item(frame, cam),
                "camera": cam}

    def item(self, frame: dict[str, Any], cam: int) -> dict[str, Any]:
        """The item's keys besides ``image`` and ``camera``, from camera ``cam`` of ``frame``."""
        return {"semantic": torch.from_numpy(frame["semantic_maps"][cam].astype("int64")),
                "depth": torch.from_numpy(frame["depth_maps"][cam].astype("float32"))}


class ImagePoolDataModule(pl.LightningDataModule):
    """Train / val image pools of one world seed (val scenes start at ``VAL_SCENE_OFFSET``, as 3D data's).

    Args:
        world: the generator (its ``image_size`` is the images').
        seed: the pool's world seed (default ``POOL_SEED``; keep it apart from the 3D runs' seeds).
        train_scenes, val_scenes, frames_per_scene, val_frames_per_scene: as ``SyntheticDataModule``.
        batch_size: images per batch.
        num_workers: DataLoader workers.
        cache_dir: on-disk frame cache, or None.
    """

    def __init__(
        self,
        world: SyntheticWorld,
        seed: int = POOL_SEED,
        train_scenes: int = 16,
        val_scenes: int = 1,
        frames_per_scene: int = 8,
        val_frames_per_scene: int | None = None,
        batch_size: int = 8,
        num_workers: int = 0,
        cache_dir: str | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(world, SyntheticWorld):
            raise ValueError(f"world: expected a SyntheticWorld, got {type(world).__name__}")
        self.world = world
        self.seed = check_int("seed", seed, 0)
        self.train_scenes = check_int("train_scenes", train_scenes, 1)
        self.val_scenes = check_int("val_scenes", val_scenes, 1)
        self.frames_per_scene = check_int("frames_per_scene", frames_per_scene, 1)
        self.val_frames_per_scene = (self.frames_per_scene if val_frames_per_scene is None
                                     else check_int("val_frames_per_scene", val_frames_per_scene, 1))
        self.batch_size = check_int("batch_size", batch_size, 1)
        self.num_workers = check_int("num_workers", num_workers, 0)
        self.cache_dir = cache_dir
        self.train_set: ImagePoolDataset | None = None
        self.val_set: ImagePoolDataset | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        return self.world.image_size

    def _pool(self, scenes: list[int], frames: int) -> ImagePoolDataset:
        return ImagePoolDataset(SyntheticDataset(self.world, self.seed, scenes, frames, self.cache_dir,
                                                 load_images=True, load_semantics=True))

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            self.train_set = self._pool(list(range(self.train_scenes)), self.frames_per_scene)
        if self.val_set is None:
            scenes = [VAL_SCENE_OFFSET + i for i in range(self.val_scenes)]
            self.val_set = self._pool(scenes, self.val_frames_per_scene)

    def _common(self) -> dict[str, Any]:
        return {"batch_size": self.batch_size, "num_workers": self.num_workers, "collate_fn": default_collate,
                "persistent_workers": self.num_workers > 0}

    def train_dataloader(self) -> DataLoader:
        self.setup()
        return ResumableDataLoader(self.train_set, shuffle=True, seed=self.seed, **self._common())

    def val_dataloader(self) -> DataLoader:
        self.setup()
        return DataLoader(self.val_set, shuffle=False, **self._common())


__all__ = ["POOL_SEED", "ImagePoolDataModule", "ImagePoolDataset"]
