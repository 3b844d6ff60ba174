"""Fixtures shared by the synthetic world's render-path tests: a small world and scene states with every kind of
surface in view."""
from __future__ import annotations

import pytest

from unipad.data.synthetic.world import SyntheticWorld

H, W = 48, 80


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=256, n_objects=60)


@pytest.fixture(scope="module")
def states(world):
    """Scene states with roads, buildings, vegetation and objects in view (seed 0)."""
    return [world.frame_state(0, s, f) for s, f in ((0, 0), (1, 3), (2, 5), (3, 1))]
