"""Known-answer tests of the synthetic world's multi-sweep LiDAR (time-lag column, motion compensation)."""
from __future__ import annotations

import numpy as np
import pytest

from unipad.data.classes import SEG_INDEX
from unipad.data.points import RING, TIME_LAG, keyframe_mask
from unipad.data.synthetic import world as world_mod
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.world import SWEEP_MIN_DISTANCE, SyntheticWorld

H, W = 16, 24
DT = 0.05


def make(**kw) -> SyntheticWorld:
    return SyntheticWorld(**{"image_size": (H, W), "lidar_azimuth_steps": 256, "sweeps": 3, "sweep_dt": DT, **kw})


def blocks(points: np.ndarray, sweeps: int, dt: float) -> list[np.ndarray]:
    """The rows of each sweep k = 0..sweeps-1 (time_lag == k * dt), checking they come in that order."""
    lag = points[:, TIME_LAG]
    assert np.all(np.diff(lag) >= 0)  # keyframe first, then k = 1, 2, ...
    out = [points[lag == np.float32(k * dt)] for k in range(sweeps)]
    assert sum(len(b) for b in out) == len(points)  # no other time lag
    return out


def closest(scene, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance [P] to the scene's surface, lidarseg label [P] of the nearest triangle)."""
    o3d = scene.o3d
    cp = scene.scene.compute_closest_points(o3d.core.Tensor(np.ascontiguousarray(xyz, dtype=np.float32)))
    dist = np.linalg.norm(cp["points"].numpy().astype(np.float64) - xyz, axis=1)
    return dist, scene.attrs.label[cp["primitive_ids"].numpy().astype(np.int64)]


def test_stationary_ego_in_a_static_scene_repeats_the_keyframe():
    w = make(n_objects=0, ego_speed_range=(0.0, 0.0))
    f = w.frame(0, 0, 1, cameras=False)
    key, s1, s2 = blocks(f["points"], 3, DT)
    assert len(key) > 3000
    for k, s in ((1, s1), (2, s2)):  # same rays on the same surfaces: the same points, time lag k * dt
        np.testing.assert_allclose(s[:, :TIME_LAG], key[:, :TIME_LAG], rtol=0, atol=1e-5)  # float64 pose round trip
        np.testing.assert_array_equal(s[:, RING], key[:, RING])
        assert np.all(s[:, TIME_LAG] == np.float32(k * DT))
    assert np.all(key[:, TIME_LAG] == 0) and keyframe_mask(f["points"]).sum() == len(key)


def test_moving_ego_sweeps_land_on_the_road_plane_and_the_walls():
    speed = 8.0
    w = make(n_objects=0, ego_speed_range=(speed, speed), straight_prob=1.0)
    f = w.frame(0, 0, 1, cameras=False)
    st = w.frame_state(0, 0, 1)
    _, *sweeps = blocks(f["points"], 3, DT)
    for k, s in enumerate(sweeps, start=1):
        xyz = s[:, :3].astype(np.float64)
        dist, label = closest(st.scene, xyz)
        assert dist.max() < 1e-3, k  # every sweep point lies on a surface of the (static) keyframe scene
        road = label == SEG_INDEX["driveable_surface"]
        walls = label == SEG_INDEX["manmade"]
        assert road.sum() > 1000 and walls.sum() > 200
        np.testing.assert_allclose(xyz[road, 2], -w.lidar_height, atol=1e-4)  # the flat road, z = -lidar_height
        # the road return of ring r from the sweep's sensor (k * dt * speed behind on a straight road) is at
        # range lidar_height / sin(-elevation r): the points were cast there and moved into the keyframe frame
        origin = np.array([-speed * k * DT, 0.0, 0.0])
        rng = np.linalg.norm(xyz[road] - origin, axis=1)
        elev = w.lidar.elevations[s[road, RING].astype(int)]
        np.testing.assert_allclose(rng, w.lidar_height / np.sin(-elev), atol=1e-3)
        assert np.all(s[:, TIME_LAG] == np.float32(k * DT))


def test_objects_move_between_sweeps():
    """Each sweep sees the scene at its own time t - k * sweep_dt, objects included."""
    w = make(n_objects=60, sweep_dt=0.1)
    f = w.frame(0, 0, 1, cameras=False)
    key_state = w.frame_state(0, 0, 1)
    _, *sweeps = blocks(f["points"], 3, 0.1)
    for k, s in enumerate(sweeps, start=1):
        own = w.state_at(0, 0, 1 * w.dt - k * 0.1)
        rel = np.linalg.inv(key_state.lidar2world) @ own.lidar2world
        in_own = (s[:, :3].astype(np.float64) - rel[:3, 3]) @ rel[:3, :3]  # back into that sweep's LiDAR frame
        assert closest(own.scene, in_own)[0].max() < 1e-3
        assert (closest(key_state.scene, s[:, :3].astype(np.float64))[0] > 0.05).sum() > 10  # moving objects


def test_sweeps_leave_keyframe_labels_counts_and_points_unchanged():
    one, three = make(n_objects=60, sweeps=1), make(n_objects=60)
    a, b = one.frame(0, 2, 1, cameras=False), three.frame(0, 2, 1, cameras=False)
    n = len(a["points"])
    assert len(b["points"]) > 2 * n
    np.testing.assert_array_equal(b["points"][:n], a["points"])
    np.testing.assert_array_equal(b["point_labels"][:n], a["point_labels"])
    np.testing.assert_array_equal(b["point_instances"][:n], a["point_instances"])
    assert np.all(b["point_labels"][n:] == 0) and np.all(b["point_instances"][n:] == 0)  # sweeps are unlabelled
    np.testing.assert_array_equal(b["num_lidar_pts"], a["num_lidar_pts"])  # keyframe points only
    assert b["points"].shape[1] == 6 and b["point_labels"].shape == b["point_instances"].shape == (len(b["points"]),)


def test_close_sweep_points_are_removed():
    """A beam at -80 degrees hits the road 0.32 m from the sensor: kept in the keyframe, dropped from sweeps."""
    w = make(n_objects=0, ego_speed_range=(0.0, 0.0), lidar_elevation_deg=(10.0, -80.0))
    key, s1, _ = blocks(w.frame(0, 0, 0, cameras=False)["points"], 3, DT)
    close = (np.abs(key[:, 0]) < SWEEP_MIN_DISTANCE) & (np.abs(key[:, 1]) < SWEEP_MIN_DISTANCE)
    assert close.sum() > 50
    np.testing.assert_allclose(s1[:, :TIME_LAG], key[~close, :TIME_LAG], rtol=0, atol=1e-5)


def test_sweeps_key_the_frame_cache_and_the_generator_version(monkeypatch):
    a = SyntheticDataset(make(sweeps=1), 0, [0], 1, cache_dir="/unused")
    b = SyntheticDataset(make(sweeps=3), 0, [0], 1, cache_dir="/unused")
    assert a.cache_path(0, 0) != b.cache_path(0, 0)
    assert world_mod.GENERATOR_VERSION >= 2  # v2: the 6-column point layout and sweeps
    monkeypatch.setattr(world_mod, "GENERATOR_VERSION", world_mod.GENERATOR_VERSION - 1)
    stale = SyntheticDataset(make(sweeps=1), 0, [0], 1, cache_dir="/unused")
    assert stale.cache_path(0, 0) != a.cache_path(0, 0)


@pytest.mark.parametrize("bad", [{"sweeps": 0}, {"sweeps": 1.5}, {"sweep_dt": -0.05}, {"sweep_dt": float("inf")}])
def test_bad_sweep_arguments(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        make(**bad)
