"""``data=synthetic_nuscenes``: the synthetic world as a nuScenes data set, read by the nuScenes DataModule.

The world is exported once (:func:`unipad.data.synthetic.export_nuscenes.export_nuscenes`) into
``export_dir/<version>-<key>``, where the key hashes everything the export depends on, and then read
exactly like real nuScenes. Runs on it get sample tokens and a devkit root, so detection and
segmentation are scored by the devkit's own evaluators.
"""
from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any

from unipad.artifacts.filelock import exclusive_lock
from unipad.data.nuscenes.datamodule import NuScenesDataModule
from unipad.data.synthetic import export_nuscenes as exporter
from unipad.data.synthetic.world import GENERATOR_VERSION, SyntheticWorld

log = logging.getLogger("unipad")


def export_key(world: SyntheticWorld, seed: int, train_scenes: int, val_scenes: int, frames_per_scene: int,
               version: str) -> str:
    """Hash of every input of an export (world config, generator version, seed, scenes, frames, version)."""
    blob = json.dumps({"world": world.config(), "generator": GENERATOR_VERSION, "format": exporter.EXPORT_FORMAT,
                       "seed": seed, "train": train_scenes, "val": val_scenes, "frames": frames_per_scene,
                       "version": version}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def ensure_export(world: SyntheticWorld, export_dir: str | Path, seed: int, train_scenes: int, val_scenes: int,
                  frames_per_scene: int, version: str) -> Path:
    """The data root of this export, writing it first if it does not exist yet.

    Safe across processes (two ``prepare_data.py``, the jobs of a sweep): the export is written under the lock
    ``<export_dir>/.<version>-<key>.lock`` (:func:`unipad.artifacts.filelock.exclusive_lock`), so one process
    writes it and the others wait and read it; the exporter renames the finished folder into place.
    """
    key = export_key(world, seed, train_scenes, val_scenes, frames_per_scene, version)
    root = Path(export_dir) / f"{version}-{key}"
    if (root / exporter.EXPORT_INFO).is_file():
        return root
    with exclusive_lock(root.parent / f".{root.name}.lock", f"synthetic nuScenes export {root}"):
        if not (root / exporter.EXPORT_INFO).is_file():  # (written by the process this one waited for)
            log.info("exporting the synthetic world as nuScenes %s into %s", version, root)
            exporter.export_nuscenes(root, world, seed=seed, train_scenes=train_scenes, val_scenes=val_scenes,
                                     frames_per_scene=frames_per_scene, version=version)
    return root


class SyntheticNuScenesDataModule(NuScenesDataModule):
    """NuScenesDataModule over an export of the synthetic world.

    Args:
        world, seed, train_scenes, val_scenes, frames_per_scene: what to export (scene indices as in
            :class:`unipad.data.synthetic.datamodule.SyntheticDataModule`, so frames match it).
        export_dir: folder holding the cached exports.
        root: must be None (the export decides it).
        **kwargs: every other :class:`NuScenesDataModule` argument.
    """

    def __init__(self, world: SyntheticWorld, export_dir: str, seed: int = 0, train_scenes: int = 4,
                 val_scenes: int = 1, frames_per_scene: int = 8, root: str | None = None,
                 version: str = "v1.0-mini", **kwargs: Any) -> None:
        if root is not None:
            raise ValueError(f"data.root={root!r}: data=synthetic_nuscenes exports its own root; use data=nuscenes "
                             "to read an existing data set")
        if not isinstance(world, SyntheticWorld):
            raise ValueError(f"data.world: expected a SyntheticWorld, got {type(world).__name__}")
        self.world = world
        data_root = ensure_export(world, export_dir, seed, train_scenes, val_scenes, frames_per_scene, version)
        # a trainval export holds only some of the split's scenes: it is read and scored by its custom splits
        kwargs.setdefault("splits", {"v1.0-mini": {"train": "mini_train", "val": "mini_val"},
                                     "v1.0-trainval": dict(exporter.CUSTOM_SPLITS)})
        super().__init__(root=str(data_root), version=version, **kwargs)
