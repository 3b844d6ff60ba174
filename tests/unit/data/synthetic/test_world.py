"""Known-answer tests of the synthetic world (geometry is exact, so most checks are tight)."""
from __future__ import annotations

import ctypes
import importlib

import numpy as np
import pytest
import torch

from unipad.data import classes as C
from unipad.data import open3d_import as oi
from unipad.data.points import POINT_COLUMNS, RING, TIME_LAG
from unipad.data.synthetic import sensors as S
from unipad.data.synthetic.objects import MEAN_SIZES
from unipad.data.synthetic.world import SyntheticWorld
from unipad.geometry import project_points

H, W = 64, 112
SEG = C.SEG_INDEX
FLAT = [SEG[n] for n in ("driveable_surface", "other_flat", "sidewalk", "terrain")]


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=512, n_objects=60)


@pytest.fixture(scope="module")
def frames(world):
    """Frame 0 of scenes 0..2 and frame 1 of scene 0 (seed 0)."""
    out = {(s, 0): world.frame(0, s, 0) for s in range(3)}
    out[(0, 1)] = world.frame(0, 0, 1)
    return out


def test_class_vocabularies_match_devkit():
    assert C.DETECTION_CLASSES == ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian",
                                   "motorcycle", "bicycle", "traffic_cone", "barrier")
    assert len(C.LIDARSEG_CLASSES) == 17 and C.LIDARSEG_CLASSES[0] == "ignore" and C.NUM_LIDARSEG_CLASSES == 16
    assert [C.LIDARSEG_CLASSES[i] for i in C.DETECTION_TO_LIDARSEG] == list(C.DETECTION_CLASSES)
    assert all(C.LIDARSEG_TO_DETECTION[C.DETECTION_TO_LIDARSEG[d]] == d for d in range(10))
    try:
        from nuscenes.eval.detection.constants import DETECTION_NAMES
        from nuscenes.eval.lidarseg.utils import LidarsegClassMapper
    except ImportError:
        pytest.skip("nuscenes-devkit not installed")
    assert tuple(DETECTION_NAMES) == C.DETECTION_CLASSES
    mapper = object.__new__(LidarsegClassMapper)
    mapper.ignore_class = LidarsegClassMapper.get_ignore_class()
    coarse = mapper.get_coarse2idx()
    assert {n: i for i, n in enumerate(C.LIDARSEG_CLASSES)} == coarse


def test_open3d_import_falls_back_to_libusb_package(monkeypatch):
    real = importlib.import_module
    calls = {"import": 0, "cdll": []}

    def fake_import(name, *a, **k):
        if name == "open3d":
            calls["import"] += 1
            if calls["import"] == 1:
                raise OSError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")
        return real(name, *a, **k)

    monkeypatch.setattr(oi.importlib, "import_module", fake_import)
    monkeypatch.setattr(oi.ctypes, "CDLL", lambda path, mode=0: calls["cdll"].append((path, mode)))
    oi.import_open3d.cache_clear()
    try:
        mod = oi.import_open3d()
        assert hasattr(mod.t.geometry, "RaycastingScene")
        assert calls["import"] == 2 and len(calls["cdll"]) == 1
        path, mode = calls["cdll"][0]
        assert "libusb" in path and mode == ctypes.RTLD_GLOBAL
        # both attempts failing gives a one-line fix
        calls["import"] = -10

        def always_fail(name, *a, **k):
            if name == "open3d":
                raise OSError("libusb-1.0.so.0: cannot open shared object file")
            return real(name, *a, **k)

        monkeypatch.setattr(oi.importlib, "import_module", always_fail)
        oi.import_open3d.cache_clear()
        with pytest.raises(ImportError, match="apt-get install -y libusb-1.0-0"):
            oi.import_open3d()
    finally:
        oi.import_open3d.cache_clear()


def test_frame_keys_shapes_dtypes(frames):
    f = frames[(0, 0)]
    P, M = len(f["points"]), len(f["boxes"])
    assert f["points"].dtype == np.float32 and f["points"].shape == (P, 6) and P > 5000
    assert POINT_COLUMNS == ("x", "y", "z", "intensity", "time_lag", "ring")
    assert f["point_labels"].dtype == np.int64 and f["point_labels"].shape == (P,)
    assert f["point_labels"].min() >= 1 and f["point_labels"].max() <= 16
    assert f["images"].shape == (6, 3, H, W) and f["images"].dtype == np.uint8
    assert f["depth_maps"].shape == (6, H, W) and f["depth_maps"].dtype == np.float32
    assert f["intrinsics"].shape == (6, 3, 3)
    assert f["cam2lidar"].shape == f["lidar2img"].shape == (6, 4, 4)
    assert f["boxes"].shape == (M, 9) and f["boxes"].dtype == np.float32 and M > 5
    assert f["box_labels"].shape == f["box_instance_ids"].shape == f["num_lidar_pts"].shape == (M,)
    assert f["lidar2world"].dtype == np.float64 and f["lidar2world"].shape == (4, 4)
    assert f["cam_names"] == list(S.CAMERA_NAMES) and f["scene"] == "syn-0-00000" and f["frame"] == 0
    assert f["image_size"] == (H, W)
    # points within max range, rings valid, intensities in 0..255
    r = np.linalg.norm(f["points"][:, :3], axis=1)
    assert r.max() <= 70.0 + 1e-3
    rings = set(np.unique(f["points"][:, RING]).astype(int))
    assert rings <= set(range(32)) and len(rings) >= 20
    assert f["points"][:, 3].min() >= 0 and f["points"][:, 3].max() <= 255
    assert (f["points"][:, TIME_LAG] == 0).all()  # one sweep: every point is a keyframe point
    # boxes within range, num_lidar_pts equals the points of each instance
    assert np.hypot(f["boxes"][:, 0], f["boxes"][:, 1]).max() <= 60.0
    counts = np.bincount(f["point_instances"], minlength=f["box_instance_ids"].max() + 1)
    np.testing.assert_array_equal(counts[f["box_instance_ids"]], f["num_lidar_pts"])


def test_determinism_and_seed_dependence(world, frames):
    again = SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=512, n_objects=60).frame(0, 0, 1)
    ref = frames[(0, 1)]
    for k, v in ref.items():
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(v, again[k], err_msg=k)
        else:
            assert v == again[k], k
    other = world.frame(1, 0, 1)
    assert other["points"].shape != ref["points"].shape or not np.array_equal(other["points"], ref["points"])
    assert not np.array_equal(other["images"], ref["images"])
    assert not np.array_equal(frames[(1, 0)]["images"], frames[(0, 0)]["images"])  # scenes differ too


def test_lidar_ground_range_is_the_analytic_plane_intersection(world, frames):
    for (scene, frame), f in frames.items():
        p = f["points"]
        road = f["point_labels"] == SEG["driveable_surface"]
        assert road.sum() > 1000
        rng = np.linalg.norm(p[road, :3].astype(np.float64), axis=1)
        elev = world.lidar.elevations[p[road, RING].astype(int)]
        assert (elev < 0).all()
        expected = world.lidar_height / np.sin(-elev)
        assert np.abs(rng - expected).max() < 1e-3, (scene, frame)
        assert np.abs(p[road, 2] + world.lidar_height).max() < 1e-4


def test_lidar_ring_elevations():
    spec = S.LidarSpec.make(32, 16, 10.0, -30.0, 70.0)
    np.testing.assert_allclose(np.rad2deg(spec.elevations), np.linspace(10, -30, 32))
    d = spec.directions.reshape(16, 32, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.rad2deg(np.arcsin(d[..., 2])), np.broadcast_to(np.linspace(10, -30, 32), (16, 32)),
                               atol=1e-4)


def test_camera_rig_layout(world):
    rig = world.rig
    fwd = rig.cam2lidar[:, :3, 2]  # camera z axis in the LiDAR frame
    yaws = np.rad2deg(np.arctan2(fwd[:, 1], fwd[:, 0]))
    diff = (yaws - np.array([0, -55, 55, 180, 110, -110]) + 180) % 360 - 180
    np.testing.assert_allclose(diff, 0, atol=1e-9)
    assert np.allclose(rig.cam2lidar[:, :3, 1], [0, 0, -1])  # image y points down
    hfov = 2 * np.rad2deg(np.arctan((W / 2) / rig.intrinsics[:, 0, 0]))
    np.testing.assert_allclose(hfov, [70, 70, 70, 110, 70, 70])
    assert (rig.cam2lidar[:, 2, 3] < 0).all()  # mounted below the LiDAR
    assert rig.cam2lidar[0, 0, 3] > 0 > rig.cam2lidar[3, 0, 3]  # CAM_FRONT ahead of, CAM_BACK behind the LiDAR


def test_camera_ground_depth_is_exact(world, frames):
    """Bottom rows of CAM_FRONT see the (empty) ego lane: z-depth = h_cam / ray slope, exactly."""
    f = frames[(0, 0)]
    K = f["intrinsics"][0].astype(np.float64)
    h_cam = world.lidar_height + float(world.rig.cam2lidar[0, 2, 3])
    rows = np.arange(H - 3, H)
    cols = np.arange(W // 2 - 10, W // 2 + 10)
    slope = (rows + 0.5 - K[1, 2]) / K[1, 1]
    expected = np.broadcast_to((h_cam / slope)[:, None], (len(rows), len(cols)))
    np.testing.assert_allclose(f["depth_maps"][0][np.ix_(rows, cols)], expected, rtol=1e-5)
    # back-project the whole depth map: every ground pixel of every camera lies on z = -lidar_height
    for cam in range(6):
        d = f["depth_maps"][cam].astype(np.float64)
        r, c = np.nonzero(d > 0)
        pix = np.stack([(c + 0.5) * d[r, c], (r + 0.5) * d[r, c], d[r, c]], axis=1)
        cam_pts = pix @ np.linalg.inv(K if cam != 3 else f["intrinsics"][3].astype(np.float64)).T
        pts = cam_pts @ world.rig.cam2lidar[cam, :3, :3].T + world.rig.cam2lidar[cam, :3, 3]
        assert pts[:, 2].min() > -world.lidar_height - 1e-3  # nothing below the road
    # and the sky (depth 0) exists above the horizon only
    assert (f["depth_maps"][0][: H // 4] == 0).any() and (f["depth_maps"][0][H // 2 + 2:] > 0).all()


def test_projected_lidar_points_match_depth_maps(world, frames):
    """A LiDAR point visible from a camera projects onto a pixel whose depth is its camera z.

    The pixel is sampled through its centre, not through the point, so the match is exact up
    to the depth change across one pixel footprint (and pixels straddling an edge)."""
    f = frames[(0, 0)]
    st = world.frame_state(0, 0, 0)
    q = f["points"][~np.isin(f["point_labels"], FLAT), :3].astype(np.float64)  # surfaces facing the cameras
    uv, z = project_points(torch.from_numpy(q)[None].expand(6, -1, -1), torch.from_numpy(f["lidar2img"]).double())
    rel = []
    for cam in range(6):
        u, v, zz = uv[cam, :, 0].numpy(), uv[cam, :, 1].numpy(), z[cam].numpy()
        ok = (zz > 0.5) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        origin = world.rig.cam2lidar[cam, :3, 3]
        seg = q[ok] - origin  # unoccluded: nothing on the segment camera -> point
        rays = np.concatenate([np.broadcast_to(origin, seg.shape), seg], axis=1).astype(np.float32)
        blocked = st.scene.scene.test_occlusions(st.scene.o3d.core.Tensor(rays), tnear=0.0, tfar=0.999).numpy()
        d = f["depth_maps"][cam][v[ok].astype(int), u[ok].astype(int)]
        rel.append((np.abs(d - zz[ok]) / zz[ok])[~blocked.astype(bool)])
    rel = np.concatenate(rel)
    assert len(rel) > 2000
    assert np.median(rel) < 0.005 and (rel < 0.02).mean() > 0.9


def test_all_classes_appear(frames):
    seen_det, seen_seg = set(), set()
    for (s, fr), f in frames.items():
        if fr == 0:
            seen_det |= set(f["box_labels"][f["num_lidar_pts"] > 0].tolist())
            seen_seg |= set(f["point_labels"].tolist())
    assert seen_det == set(range(10))
    assert seen_seg == set(range(1, 17))


def test_box_sizes_are_nuscenes_like(frames):
    f = frames[(0, 0)]
    for lab in np.unique(f["box_labels"]):
        mean = np.array(MEAN_SIZES[C.DETECTION_CLASSES[lab]])
        sizes = f["boxes"][f["box_labels"] == lab, 3:6]
        assert (sizes > 0.85 * mean).all() and (sizes < 1.15 * mean).all()


def test_boxes_contain_their_points(frames):
    for f in frames.values():
        p, inst = f["points"], f["point_instances"]
        for b, lab, iid in zip(f["boxes"], f["box_labels"], f["box_instance_ids"]):
            m = inst == iid
            if not m.any():
                continue
            assert (f["point_labels"][m] == C.DETECTION_TO_LIDARSEG[lab]).all()
            c, s = np.cos(b[6]), np.sin(b[6])
            d = p[m, :3] - b[:3]
            local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
            assert (np.abs(local) <= b[3:6] / 2 + 2e-3).all(), C.DETECTION_CLASSES[lab]
        # every object point belongs to an object class
        obj = inst > 0
        assert set(np.unique(f["point_labels"][obj])) <= set(C.DETECTION_TO_LIDARSEG)
        assert not set(np.unique(f["point_labels"][~obj])) & set(C.DETECTION_TO_LIDARSEG)


def test_motion_is_constant_velocity_on_a_straight_road():
    w = SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=256, n_objects=40, straight_prob=1.0)
    f0, f1 = w.frame(3, 0, 0, cameras=False), w.frame(3, 0, 1, cameras=False)

    def world_boxes(f):
        T = f["lidar2world"]
        c = f["boxes"][:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        v = f["boxes"][:, 7:9].astype(np.float64) @ T[:2, :2].T
        return dict(zip(f["box_instance_ids"].tolist(), zip(c, v)))

    b0, b1 = world_boxes(f0), world_boxes(f1)
    common = sorted(set(b0) & set(b1))
    assert len(common) > 10
    moving = 0
    for i in common:
        (c0, v0), (c1, v1) = b0[i], b1[i]
        np.testing.assert_allclose((c1 - c0)[:2] / w.dt, v0, atol=2e-3)
        np.testing.assert_allclose(v0, v1, atol=1e-4)
        assert abs(c1[2] - c0[2]) < 1e-4
        moving += np.linalg.norm(v0) > 0.5
    assert moving >= 3
    # the ego moved forward along the road; the road stays at z = -lidar_height
    step = f1["lidar2world"][:3, 3] - f0["lidar2world"][:3, 3]
    assert 0 < step[0] and abs(step[2]) < 1e-12
    road = f1["point_labels"] == SEG["driveable_surface"]
    assert np.abs(f1["points"][road, 2] + w.lidar_height).max() < 1e-4
    assert f1["timestamp"] - f0["timestamp"] == pytest.approx(0.5)


def test_images_carry_texture(world, frames):
    """Inside one class region (road, buildings) the image is not flat; the sky has a gradient."""
    f = frames[(0, 0)]
    st = world.frame_state(0, 0, 0)
    stds = {}
    for cam in (0, 2):
        origin, dirs = world.rig.pixel_rays(cam)
        hit = st.scene.cast(origin, dirs)
        label = np.where(hit["prim"] >= 0, st.scene.attrs.label[hit["prim"]], 0).reshape(H, W)
        np.testing.assert_array_equal(label == 0, f["depth_maps"][cam] == 0)
        grey = f["images"][cam].astype(np.float64).mean(0)
        for cls in ("driveable_surface", "manmade"):
            region = grey[label == SEG[cls]]
            if region.size > 50:
                stds[(cam, cls)] = region.std()
    assert len(stds) >= 3 and min(stds.values()) > 3.0, stds
    sky = f["images"][0].astype(np.float64).mean(0)
    sky_rows = [sky[r][f["depth_maps"][0][r] == 0].mean() for r in range(4) if (f["depth_maps"][0][r] == 0).any()]
    assert len(sky_rows) >= 2 and np.ptp(sky_rows) > 0.5


def test_bad_inputs(world):
    with pytest.raises(ValueError, match="image_size"):
        SyntheticWorld(image_size=(0, 10))
    with pytest.raises(ValueError, match="lidar_beams"):
        SyntheticWorld(lidar_beams=1)
    with pytest.raises(ValueError, match="max_range"):
        SyntheticWorld(max_range=-1.0)
    with pytest.raises(ValueError, match="lidar_elevation_deg"):
        SyntheticWorld(lidar_elevation_deg=(-30.0, 10.0))
    with pytest.raises(ValueError, match="seed"):
        world.frame(-1, 0, 0)
    with pytest.raises(ValueError, match="frame"):
        world.frame(0, 0, 1.5)
    with pytest.raises(ValueError, match="frame=10000: the ego .* would be off the road"):
        world.frame(0, 0, 10_000, cameras=False)
    with pytest.raises(ValueError, match="sweeps"):
        SyntheticWorld(sweeps=0)
    with pytest.raises(ValueError, match="sweep_dt"):
        SyntheticWorld(sweep_dt=0.0)
    # sweeps reach back before the road's start: named in one line
    early = SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=16, n_objects=0, ego_start=0.0, sweeps=2,
                           ego_speed_range=(5.0, 5.0))
    with pytest.raises(ValueError, match=r"frame=0, sweep 1: the ego \(at s=-0.2 m\) would be off the road"):
        early.frame(0, 0, 0, cameras=False)


def test_config_hash_tracks_config():
    a = SyntheticWorld(image_size=(H, W))
    assert a.config_hash() == SyntheticWorld(image_size=[H, W]).config_hash()
    assert a.config_hash() != SyntheticWorld(image_size=(H, W), max_range=50.0).config_hash()
    assert a.config_hash() != SyntheticWorld(image_size=(H, W), sweeps=2).config_hash()
    assert a.config_hash() != SyntheticWorld(image_size=(H, W), sweep_dt=0.1).config_hash()
