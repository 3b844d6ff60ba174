"""The LightningDataModule base of every data source: the data-set facts a model is built from, and the loaders.

A subclass sets ``batch_size`` and ``num_workers`` and provides ``camera_names`` (the order of a
batch's camera axis N) and ``image_size``; the point columns and class vocabularies are the same
for every source. Batches are ``collate_frames`` of the data set's samples.
"""
from __future__ import annotations

import lightning.pytorch as pl
from torch.utils.data import DataLoader, Dataset

from unipad.data.classes import DETECTION_CLASSES, LIDARSEG_CLASSES
from unipad.data.collate import collate_frames
from unipad.data.points import POINT_COLUMNS
from unipad.data.samplers import ResumableDataLoader


class SensorDataModule(pl.LightningDataModule):
    """Data-set facts (nothing about the model) and the train / eval loaders of one data source."""

    batch_size: int
    num_workers: int

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Camera channels in the order of a batch's images [B, N, 3, H, W] and lidar2img [B, N, 4, 4]."""
        raise NotImplementedError

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the images in a batch."""
        raise NotImplementedError

    @property
    def num_cameras(self) -> int:
        return len(self.camera_names)

    @property
    def point_features(self) -> tuple[str, ...]:
        """Column names of ``points`` (``unipad.data.points``): x, y, z, intensity, time_lag, ring."""
        return POINT_COLUMNS

    @property
    def detection_classes(self) -> tuple[str, ...]:
        return DETECTION_CLASSES

    @property
    def lidarseg_classes(self) -> tuple[str, ...]:
        return LIDARSEG_CLASSES

    def make_loader(self, dataset: Dataset, train: bool, seed: int = 0, with_epoch: bool = False) -> DataLoader:
        """Train: the seeded, shuffled order whose position is checkpointed (exact mid-epoch resume), sharded
        over DDP ranks (``with_epoch``: items are (index, epoch)); eval: the data set in order."""
        common = {"batch_size": self.batch_size, "num_workers": self.num_workers, "collate_fn": collate_frames,
                  "persistent_workers": self.num_workers > 0}
        if train:
            return ResumableDataLoader(dataset, shuffle=True, seed=seed, with_epoch=with_epoch, **common)
        return DataLoader(dataset, shuffle=False, **common)


__all__ = ["SensorDataModule"]
