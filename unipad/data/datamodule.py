"""The LightningDataModule base of every data source: the data-set facts a model is built from, and the loaders.

A subclass sets ``batch_size`` and ``num_workers`` and provides ``camera_names`` (the order of a
batch's camera axis N) and ``image_size``; the point columns and class vocabularies are the same
for every source. Batches are ``collate_frames`` of the data set's samples.

Train-loader options shared by every source, accepted as keyword arguments by every subclass's constructor
(added here, so ``data.cbgs=true`` works for any ``data`` option):

* ``cbgs`` (default False): class-balanced grouping and sampling (``samplers.CBGSDataset``), as the official
  LiDAR fine-tunes;
* GT-paste needs no option here: an ``ObjectPaste`` step in the training set's transform gets its object
  database (built once from the training set) when the train loader is made; with items ``(index, epoch)``
  each step with ``set_epoch`` (GT-paste off in the last epochs) is told the epoch of the item it transforms
  (:class:`EpochSteps`).
"""
from __future__ import annotations

import functools
import inspect

import lightning.pytorch as pl
from torch.utils.data import DataLoader, Dataset

from unipad.data.classes import DETECTION_CLASSES, LIDARSEG_CLASSES
from unipad.data.collate import collate_frames
from unipad.data.points import POINT_COLUMNS
from unipad.data.samplers import CBGSDataset, ResumableDataLoader
from unipad.data.transforms import attach_steps, transform_steps
from unipad.types import DevkitData


class EpochSteps(Dataset):
    """A train set whose items ``(index, epoch)`` first tell its transform steps with ``set_epoch`` their epoch.

    It runs where the item is loaded (the DataLoader worker, persistent or not), and the epoch is the sampler's,
    which resume restores, so a resumed run switches in the same epoch as an uninterrupted one.
    """

    def __init__(self, dataset: Dataset, steps: list) -> None:
        self.dataset, self.steps = dataset, steps

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, item: tuple[int, int]):
        for step in self.steps:
            step.set_epoch(int(item[1]))
        return self.dataset[item]


def epoch_steps(dataset: Dataset) -> list:
    """The steps with ``set_epoch`` of the transform behind ``dataset`` (through ``Subset`` / balancing wrappers)."""
    return [s for s in transform_steps(dataset) if hasattr(s, "set_epoch")]


def _check_bool(key: str, value: object) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{key}={value!r}: expected true or false")  # noqa: TRY004
    return value


class SensorDataModule(pl.LightningDataModule):
    """Data-set facts (nothing about the model) and the train / eval loaders of one data source."""

    batch_size: int
    num_workers: int
    cbgs: bool = False

    def __init_subclass__(cls, **kwargs) -> None:
        """Give the subclass's constructor the keyword ``cbgs`` (unless it declares it itself)."""
        super().__init_subclass__(**kwargs)
        init = cls.__dict__.get("__init__")
        if init is None or "cbgs" in inspect.signature(init).parameters:
            return

        @functools.wraps(init)
        def __init__(self, *args, cbgs: bool = False, **kw) -> None:
            init(self, *args, **kw)
            self.cbgs = _check_bool("data.cbgs", cbgs)

        cls.__init__ = __init__

    def devkit_data(self) -> DevkitData | None:
        """Where the validation frames sit in a nuScenes-format data root, for devkit scoring; None (this base and
        plain synthetic data): the frames have no nuScenes tables, so the evaluators' devkit scoring is off."""
        return None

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
        over DDP ranks (``with_epoch``: items are (index, epoch)), over the class-balanced frames with ``cbgs``,
        its GT-paste steps given their database; eval: the data set in order."""
        common = {"batch_size": self.batch_size, "num_workers": self.num_workers, "collate_fn": collate_frames,
                  "persistent_workers": self.num_workers > 0}
        if train:
            attach_steps(dataset)  # GT-paste's database, before the workers start: they inherit it
            if self.cbgs:
                dataset = CBGSDataset(dataset, len(self.detection_classes), seed)
            steps = epoch_steps(dataset)
            if steps and with_epoch:
                dataset = EpochSteps(dataset, steps)
            return ResumableDataLoader(dataset, shuffle=True, seed=seed, with_epoch=with_epoch, **common)
        return DataLoader(dataset, shuffle=False, **common)


__all__ = ["EpochSteps", "SensorDataModule", "epoch_steps"]
