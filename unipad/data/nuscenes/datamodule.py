"""LightningDataModule over a nuScenes data root (devkit-backed, through the info cache).

``data=nuscenes data.root=PATH data.version=v1.0-mini|v1.0-trainval``. Samples are the same dict
as the synthetic data set's, so ``collate_frames`` builds the same ``SensorBatch`` and every task
runs on either source. ``prepare_data`` (rank 0) builds the info cache when it is missing;
``setup`` loads it, applies the splits, the bad-sample policy and ``label_fraction``.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from torch.utils.data import DataLoader

from unipad.data.checks import check_int
from unipad.data.datamodule import SensorDataModule
from unipad.data.nuscenes import prepare, reader
from unipad.data.nuscenes.dataset import NuScenesDataset
from unipad.data.subsets import check_label_fraction, describe_subset, label_subset
from unipad.data.transforms import Compose, ImageResize, point_range_filter
from unipad.types import DevkitData

log = logging.getLogger("unipad")

DEFAULT_SPLITS: dict[str, dict[str, str]] = {
    "v1.0-mini": {"train": "mini_train", "val": "mini_val"},
    "v1.0-trainval": {"train": "train", "val": "val"},
}


def _split_value(name: str, value: Any) -> str | list[str]:
    if isinstance(value, str):
        return value
    if isinstance(value, Sequence) and all(isinstance(v, str) for v in value):
        return list(value)
    try:  # Hydra ListConfig
        items = list(value)
    except TypeError:
        items = None
    if items is not None and all(isinstance(v, str) for v in items):
        return items
    raise ValueError(f"data.{name}={value!r}: expected a split name or a list of scene names")


class NuScenesDataModule(SensorDataModule):
    """nuScenes train / val keyframes.

    Args:
        root: data root (holds ``<version>/`` tables, ``samples/``, ``sweeps/``, ``lidarseg/``).
        version: table folder, "v1.0-mini" or "v1.0-trainval".
        sweeps: LiDAR sweeps per sample including the keyframe (1 = keyframe only; 10 = the paper's input).
            Points are x, y, z, intensity, time_lag (s, 0 for the keyframe), ring (``unipad.data.points``).
        sweep_min_distance: drop sweep points within this |x|, |y| box around the sensor (m).
        cameras: channels to load in this order ([] = LiDAR only: no camera keys, faster).
        load_images: decode the camera JPEGs; False = calibrations only (intrinsics, cam2lidar, lidar2img,
            image_size; no images, no JPEG read), for LiDAR pre-training that casts rays from the cameras.
        image_size: (H, W) to resize every image to (intrinsics and lidar2img follow, also without images),
            or None = native.
        train_split / val_split: devkit split name (``mini_train``, ``train``, ...), a custom split of
            ``<root>/<version>/splits.json``, or a list of scene names; None = ``splits[version]``.
        splits: default split names per version, ``{version: {train: name, val: name}}``.
        label_fraction: fixed seeded subset of the train keyframes in (0, 1] (nested across fractions,
            independent of the model seed); 1.0 = all.
        subset_seed: seed of that subset (the data seed; keep it fixed across model seeds).
        aug_seed: seed of the per-sample train augmentation generator.
        batch_size: frames per batch.
        num_workers: DataLoader workers.
        on_bad_sample: "error" = a one-line ValueError naming the file; "skip" = drop the sample and log
            the count and the list (also stored in the info cache).
        cache_dir: folder for the auto info cache (``${paths.cache_dir}/nuscenes``).
        info_cache: explicit cache file (None = auto path under ``cache_dir``).
        train_transforms / val_transforms: transforms applied after loading (and after the resize), e.g.
            ``unipad.data.transforms.GlobalRotScaleFlip`` for training.
        progress: show a progress bar while building the cache.
        point_range: (x0, y0, z0, x1, y1, z1) metres, LiDAR frame: every train and val sample keeps only the
            points inside it, after the transforms (``transforms.PointRangeFilter``, labels with them); the
            official pipelines filter to the grid's ``pc_range``. None = no filter.
    """

    def __init__(
        self,
        root: str,
        version: str = "v1.0-mini",
        sweeps: int = 10,
        sweep_min_distance: float = 1.0,
        cameras: Sequence[str] | None = reader.CAMERA_NAMES,
        load_images: bool = True,
        image_size: Sequence[int] | None = None,
        train_split: str | Sequence[str] | None = None,
        val_split: str | Sequence[str] | None = None,
        splits: Mapping[str, Mapping[str, str]] | None = None,
        label_fraction: float = 1.0,
        subset_seed: int = 0,
        aug_seed: int = 0,
        batch_size: int = 1,
        num_workers: int = 0,
        on_bad_sample: str = "error",
        cache_dir: str | None = None,
        info_cache: str | None = None,
        train_transforms: Sequence[Callable[..., dict]] | None = None,
        val_transforms: Sequence[Callable[..., dict]] | None = None,
        progress: bool = True,
        point_range: Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        self.root = reader.check_root(root, version)
        self.version = version
        self.sweeps = check_int("data.sweeps", sweeps, 1)
        if not float(sweep_min_distance) >= 0:
            raise ValueError(f"data.sweep_min_distance={sweep_min_distance!r}: expected a distance >= 0 m")
        self.sweep_min_distance = float(sweep_min_distance)
        cams = [] if cameras is None else [str(c) for c in cameras]
        unknown = [c for c in cams if c not in reader.CAMERA_NAMES]
        if unknown or len(set(cams)) != len(cams):
            raise ValueError(f"data.cameras={cams}: expected distinct names from {list(reader.CAMERA_NAMES)}")
        self.cameras = cams
        self.load_images = bool(load_images)
        if image_size is not None:
            image_size = tuple(int(v) for v in image_size)
            if len(image_size) != 2 or min(image_size) < 8:
                raise ValueError(f"data.image_size={list(image_size)}: expected (H, W) with both >= 8, or null")
        self._image_size = image_size
        all_splits = {k: dict(v) for k, v in (splits or DEFAULT_SPLITS).items()}
        defaults = all_splits.get(version, {})
        train_split = defaults.get("train") if train_split is None else train_split
        val_split = defaults.get("val") if val_split is None else val_split
        if train_split is None:
            raise ValueError(f"data.train_split: no default split for version {version}; set data.train_split")
        self.train_split = _split_value("train_split", train_split)
        self.val_split = None if val_split is None else _split_value("val_split", val_split)
        self.label_fraction = check_label_fraction(label_fraction)
        self.subset_seed = check_int("data.subset_seed", subset_seed, 0)
        self.aug_seed = check_int("data.aug_seed", aug_seed, 0)
        self.batch_size = check_int("data.batch_size", batch_size, 1)
        self.num_workers = check_int("data.num_workers", num_workers, 0)
        if on_bad_sample not in ("error", "skip"):
            raise ValueError(f"data.on_bad_sample={on_bad_sample!r}: expected 'error' or 'skip'")
        self.on_bad_sample = on_bad_sample
        self.cache_dir = cache_dir
        self.info_cache = info_cache
        self.train_transforms = list(train_transforms or [])
        self.val_transforms = list(val_transforms or [])
        self.progress = bool(progress)
        self._filter = point_range_filter(point_range, "data.point_range")
        self.point_range = None if self._filter is None else self._filter.pc_range.tolist()
        self.infos: prepare.InfoCache | None = None
        self.skipped: list[dict[str, Any]] = []
        self.train_set: NuScenesDataset | None = None
        self.val_set: NuScenesDataset | None = None

    # -- data-set facts -------------------------------------------------------

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(self.cameras)

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the images in a batch: ``image_size`` when set, else the native size of the first camera."""
        if self._image_size is not None:
            return self._image_size
        rec = self._load_infos().records[0]
        cam = rec["cams"][self.cameras[0] if self.cameras else reader.CAMERA_NAMES[0]]
        return int(cam["height"]), int(cam["width"])

    # -- cache / splits -------------------------------------------------------

    def devkit_data(self) -> DevkitData:
        """The data root, table folder and validation split, for the evaluators' devkit scoring."""
        return DevkitData(self.root, self.version, self.val_split)

    def _cache_path(self) -> Path | None:
        return None if self.info_cache is None else Path(self.info_cache)

    def _load_infos(self) -> prepare.InfoCache:
        if self.infos is None:
            self.infos = prepare.ensure_infos(self.root, self.version, self._cache_path(), self.cache_dir,
                                              self.sweeps - 1, self.on_bad_sample, self.progress)
        return self.infos

    def prepare_data(self) -> None:
        self._load_infos()

    def split_records(self, split: str | list[str], key: str) -> list[dict[str, Any]]:
        """Records of a split, after the bad-sample policy (one-line error or a logged skip list)."""
        infos = self._load_infos()
        names = reader.resolve_split(split, infos.header["scenes"], self.root, self.version, key=f"data.{key}")
        wanted = set(names)
        bad = [b for b in infos.bad_samples if b["scene_name"] in wanted]
        if bad:
            if self.on_bad_sample == "error":
                more = f" (and {len(bad) - 1} more bad sample(s))" if len(bad) > 1 else ""
                raise ValueError(f"{bad[0]['problems'][0]}{more}; listed in info cache {infos.path}; fix the files "
                                 f"or set data.on_bad_sample=skip")
            log.warning("nuScenes %s: skipped %d bad sample(s) (listed in %s): %s", key, len(bad), infos.path,
                        "; ".join(f"{b['sample_token']} ({b['problems'][0]})" for b in bad))
            self.skipped += bad
        # a bad earlier sweep was removed from its keyframe's sweep list at prepare time
        lost = [b for b in infos.bad_sweeps if b["scene_name"] in wanted and b["position"] < self.sweeps - 1]
        if lost:
            if self.on_bad_sample == "error":
                raise ValueError(f"{lost[0]['problem']} (sweep {lost[0]['position'] + 1} of sample "
                                 f"{lost[0]['sample_token']}); listed in info cache {infos.path}; fix the files or "
                                 f"set data.on_bad_sample=skip")
            log.warning("nuScenes %s: %d bad sweep(s) left out of their keyframes' accumulation (listed in %s): %s",
                        key, len(lost), infos.path, "; ".join(sorted({b["problem"] for b in lost})))
        records = [r for r in infos.records if r["scene_name"] in wanted]
        if not records:
            raise ValueError(f"data.{key}={split}: no usable keyframe in {self.root / self.version}")
        return records

    def _transform(self, extra: list) -> Compose | None:
        """Resize (when set), the given transforms, then the point-range filter (when set)."""
        steps = ([ImageResize(self._image_size)] if self._image_size is not None and self.cameras else []) + extra
        steps += [self._filter] if self._filter is not None else []
        return Compose(steps) if steps else None

    def _dataset(self, records: list[dict[str, Any]], transforms: list) -> NuScenesDataset:
        return NuScenesDataset(self.root, records, self.cameras, self.sweeps, self.sweep_min_distance,
                               self._load_infos().lidarseg_lut, self._transform(transforms), self.on_bad_sample,
                               self.aug_seed, self.load_images)

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            records = self.split_records(self.train_split, "train_split")
            if self.label_fraction < 1.0:
                keep = label_subset(len(records), self.label_fraction, self.subset_seed)
                log.info(describe_subset("nuScenes train", len(records), self.label_fraction, len(keep), "keyframes"))
                records = [records[i] for i in keep]
            self.train_set = self._dataset(records, self.train_transforms)
        if self.val_set is None and self.val_split is not None:
            self.val_set = self._dataset(self.split_records(self.val_split, "val_split"), self.val_transforms)

    # -- loaders --------------------------------------------------------------

    def train_dataloader(self) -> DataLoader:
        # items are (index, epoch): the per-sample augmentation generator varies per epoch
        self.setup()
        return self.make_loader(self.train_set, train=True, seed=self.aug_seed, with_epoch=True)

    def val_dataloader(self) -> DataLoader:
        self.setup()
        if self.val_set is None:
            raise ValueError("data.val_split=null: no validation data; set data.val_split")
        return self.make_loader(self.val_set, train=False)

    def test_dataloader(self) -> DataLoader:
        return self.val_dataloader()


__all__ = ["DEFAULT_SPLITS", "NuScenesDataModule"]
