"""LightningDataModule over the synthetic world.

Train scenes are 0..train_scenes-1; validation scenes start at ``VAL_SCENE_OFFSET`` so they
never overlap. Frames are generated from indices only (no global RNG), so workers need
no seeding; shuffling is the train loader's seeded, resumable sampler
(:mod:`unipad.data.samplers`), sharded over DDP ranks.
"""
from __future__ import annotations

import logging
from collections.abc import Sequence

from torch.utils.data import DataLoader, Dataset, Subset

from unipad.data.checks import check_int
from unipad.data.datamodule import SensorDataModule
from unipad.data.subsets import check_label_fraction, describe_subset, label_subset
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.world import SyntheticWorld
from unipad.data.transforms import point_range_filter

log = logging.getLogger("unipad")

VAL_SCENE_OFFSET = 10_000


class SyntheticDataModule(SensorDataModule):
    """Synthetic train / val splits.

    Args:
        world: the generator (sensor rig, image size, ...).
        seed: world seed.
        train_scenes: number of training scenes (indices 0..train_scenes-1).
        val_scenes: number of validation scenes (indices VAL_SCENE_OFFSET + 0..val_scenes-1).
        frames_per_scene: frames per training scene.
        batch_size: frames per batch.
        num_workers: DataLoader workers.
        cache_dir: on-disk frame cache folder, or None.
        val_frames_per_scene: frames per validation scene (default: ``frames_per_scene``).
        label_fraction: fine-tuning on a fixed seeded subset of the training frames (the paper's
            low-label protocol, see :mod:`unipad.data.subsets`); 1.0 = every frame.
        point_range: (x0, y0, z0, x1, y1, z1) metres, LiDAR frame: every train and val sample keeps
            only the points inside it (``transforms.PointRangeFilter``, with their labels); the
            official pipelines filter to the grid's ``pc_range``. None = no filter.
        load_images: render the cameras; False = calibrations only (lidar2img, cam2lidar,
            intrinsics, image_size, cam_names), no images or depth maps, no camera raycasting.
    """

    def __init__(
        self,
        world: SyntheticWorld,
        seed: int = 0,
        train_scenes: int = 4,
        val_scenes: int = 1,
        frames_per_scene: int = 8,
        batch_size: int = 1,
        num_workers: int = 0,
        cache_dir: str | None = None,
        val_frames_per_scene: int | None = None,
        label_fraction: float = 1.0,
        point_range: Sequence[float] | None = None,
        load_images: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(world, SyntheticWorld):
            raise ValueError(f"world: expected a SyntheticWorld, got {type(world).__name__}")
        self.world = world
        self.seed = check_int("seed", seed, 0)
        self.train_scenes = check_int("train_scenes", train_scenes, 1)
        if self.train_scenes > VAL_SCENE_OFFSET:
            raise ValueError(
                f"train_scenes={train_scenes}: expected at most {VAL_SCENE_OFFSET} (val scenes start there)"
            )
        self.val_scenes = check_int("val_scenes", val_scenes, 0)
        self.frames_per_scene = check_int("frames_per_scene", frames_per_scene, 1)
        self.batch_size = check_int("batch_size", batch_size, 1)
        self.num_workers = check_int("num_workers", num_workers, 0)
        self.val_frames_per_scene = (self.frames_per_scene if val_frames_per_scene is None
                                     else check_int("val_frames_per_scene", val_frames_per_scene, 1))
        self.cache_dir = cache_dir
        self.label_fraction = check_label_fraction(label_fraction)
        self._filter = point_range_filter(point_range, "point_range")
        self.point_range = None if self._filter is None else self._filter.pc_range.tolist()
        self.load_images = bool(load_images)
        self.train_set: Dataset | None = None
        self.val_set: SyntheticDataset | None = None

    # data-set facts (nothing about the model)
    @property
    def train_scene_ids(self) -> list[int]:
        return list(range(self.train_scenes))

    @property
    def val_scene_ids(self) -> list[int]:
        return [VAL_SCENE_OFFSET + i for i in range(self.val_scenes)]

    @property
    def camera_names(self) -> tuple[str, ...]:
        return self.world.camera_names

    @property
    def image_size(self) -> tuple[int, int]:
        return self.world.image_size

    def _dataset(self, scenes: list[int], frames: int) -> SyntheticDataset:
        return SyntheticDataset(self.world, self.seed, scenes, frames, self.cache_dir, self.load_images, self._filter)

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            full = self._dataset(self.train_scene_ids, self.frames_per_scene)
            self.train_set = full
            if self.label_fraction < 1.0:
                keep = label_subset(len(full), self.label_fraction, self.seed)
                log.info(describe_subset("synthetic train", len(full), self.label_fraction, len(keep)))
                self.train_set = Subset(full, keep)
        if self.val_set is None and self.val_scenes > 0:
            self.val_set = self._dataset(self.val_scene_ids, self.val_frames_per_scene)

    def _loader(self, dataset: Dataset | None, name: str) -> DataLoader:
        if dataset is None:
            if name == "val" and self.val_scenes == 0:
                raise ValueError("val_scenes=0: no validation data; set val_scenes >= 1")
            self.setup()
            dataset = self.train_set if name == "train" else self.val_set
        return self.make_loader(dataset, train=name == "train", seed=self.seed)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, "train")

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, "val")

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, "val")
