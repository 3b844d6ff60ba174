"""One tiny synthetic nuScenes export per test process, shared by the nuScenes test modules (read-only: a test that
breaks files copies it first)."""
from __future__ import annotations

from pathlib import Path

import pytest

from unipad.data.synthetic import export_nuscenes as exporter
from unipad.data.synthetic.world import SyntheticWorld


@pytest.fixture(scope="session")
def nuscenes_world() -> SyntheticWorld:
    return SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=128, n_objects=30)


@pytest.fixture(scope="session")
def nuscenes_export(nuscenes_world, tmp_path_factory) -> Path:
    """2 train scenes (scene-0061, scene-0553) and 1 val scene (scene-0103) of 2 frames, seed 0."""
    return exporter.export_nuscenes(tmp_path_factory.mktemp("ns") / "root", nuscenes_world, seed=0, train_scenes=2,
                                    val_scenes=1, frames_per_scene=2)
