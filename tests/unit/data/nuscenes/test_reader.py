"""nuScenes reader, info cache, validation and DataModule, on a tiny synthetic export.

The key test reads the export back and checks that every tensor equals the SyntheticDataModule's
output for the same frames (the exporter writes ``world.frame(seed, scene, k)``).
"""
from __future__ import annotations

import json
import logging
import pickle
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from unipad.data.collate import collate_frames
from unipad.data.nuscenes import prepare, reader
from unipad.data.nuscenes.categories import ATTRIBUTE_NAMES
from unipad.data.nuscenes.datamodule import NuScenesDataModule
from unipad.data.nuscenes.validate import BadSampleError
from unipad.data.points import POINT_COLUMNS, RING, TIME_LAG
from unipad.data.synthetic import export_nuscenes as exporter
from unipad.data.synthetic.datamodule import SyntheticDataModule
from unipad.data.synthetic.world import SyntheticWorld

H, W = 32, 56
FRAMES = 2
TRAIN_NAMES = ["scene-0061", "scene-0553"]
VAL_NAMES = ["scene-0103"]


@pytest.fixture(scope="module")
def world(nuscenes_world) -> SyntheticWorld:
    assert nuscenes_world.image_size == (H, W)
    return nuscenes_world


@pytest.fixture(scope="module")
def export_root(nuscenes_export) -> Path:  # conftest.py: 2 train scenes + 1 val scene of FRAMES frames
    return nuscenes_export


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def synthetic(world) -> SyntheticDataModule:
    dm = SyntheticDataModule(world, seed=0, train_scenes=2, val_scenes=1, frames_per_scene=FRAMES)
    dm.setup()
    return dm


def make_dm(root, cache_dir, **kw) -> NuScenesDataModule:
    args = dict(sweeps=1, cache_dir=str(cache_dir), progress=False, train_transforms=[])
    args.update(kw)
    return NuScenesDataModule(str(root), **args)


@pytest.fixture(scope="module")
def dm(export_root, cache_dir) -> NuScenesDataModule:
    d = make_dm(export_root, cache_dir)
    d.setup()
    return d


def copy_root(export_root: Path, dst: Path) -> Path:
    shutil.copytree(export_root, dst)
    return dst


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.remainder(a + np.pi, 2 * np.pi) - np.pi


# ----------------------------------------------------------------------------- equality with synthetic


def test_reads_back_the_synthetic_frames(dm, synthetic):
    assert dm.camera_names == synthetic.camera_names and dm.num_cameras == 6
    assert dm.image_size == synthetic.image_size == (H, W)
    assert dm.detection_classes == synthetic.detection_classes
    assert dm.lidarseg_classes == synthetic.lidarseg_classes
    assert len(dm.train_set) == len(synthetic.train_set) == 2 * FRAMES
    assert len(dm.val_set) == len(synthetic.val_set) == FRAMES
    for ours, theirs, names in ((dm.train_set, synthetic.train_set, TRAIN_NAMES),
                                (dm.val_set, synthetic.val_set, VAL_NAMES)):
        for i in range(len(ours)):
            a, b = ours[i], theirs[i]
            assert a["scene"] == names[i // FRAMES] and a["frame"] == b["frame"] == i % FRAMES
            # points and labels: same float32 values, same order
            assert a["points"].dtype == torch.float32 and a["points"].shape == b["points"].shape
            torch.testing.assert_close(a["points"], b["points"], rtol=0, atol=0)
            assert a["point_labels"].dtype == torch.long
            assert torch.equal(a["point_labels"], b["point_labels"])
            # images: the JPEG round trip of the synthetic image, bit-exact; close to the original
            assert a["images"].shape == b["images"].shape == (6, 3, H, W) and a["images"].dtype == torch.float32
            for c in range(6):
                rgb8 = (b["images"][c] * 255).round().byte().permute(1, 2, 0).numpy()
                ok, enc = cv2.imencode(".jpg", np.ascontiguousarray(rgb8[..., ::-1]),
                                       [cv2.IMWRITE_JPEG_QUALITY, exporter.JPEG_QUALITY])
                want = torch.from_numpy(cv2.imdecode(enc, cv2.IMREAD_COLOR)[..., ::-1].copy()).permute(2, 0, 1)
                assert (a["images"][c] * 255 - want.float()).abs().max() <= 1.0
            assert (a["images"] - b["images"]).abs().mean() < 8 / 255
            # cameras
            torch.testing.assert_close(a["intrinsics"], b["intrinsics"], rtol=1e-6, atol=1e-4)
            torch.testing.assert_close(a["cam2lidar"], b["cam2lidar"], rtol=1e-6, atol=1e-5)
            torch.testing.assert_close(a["lidar2img"], b["lidar2img"], rtol=1e-5, atol=1e-3)
            # boxes: centre, l, w, h exact to float32; yaw mod 2 pi; devkit velocity where defined
            assert torch.equal(a["box_labels"], b["box_labels"])
            torch.testing.assert_close(a["boxes"][:, :6], b["boxes"][:, :6], rtol=1e-6, atol=1e-4)
            assert _wrap(a["boxes"][:, 6] - b["boxes"][:, 6]).abs().max() < 1e-5
            ok = a["box_velocity_valid"]
            assert ok.dtype == torch.bool and ok.float().mean() > 0.8
            torch.testing.assert_close(a["boxes"][ok, 7:], b["boxes"][ok, 7:], rtol=0, atol=0.1)
            assert torch.all(a["boxes"][~ok, 7:] == 0)  # NaN devkit velocity -> 0, flagged
            assert torch.equal(a["num_lidar_pts"], b["num_lidar_pts"])
            # meta: poses are float64 and the LiDAR pose equals the world's up to the map offset
            assert a["lidar2global"].dtype == torch.float64 and a["lidar2global"].shape == (4, 4)
            torch.testing.assert_close(a["lidar2global"][:3, :3], b["lidar2world"][:3, :3], rtol=0, atol=1e-9)
            torch.testing.assert_close(a["ego2global"] @ a["lidar2ego"], a["lidar2global"], rtol=0, atol=1e-9)
            assert isinstance(a["sample_token"], str) and len(a["sample_token"]) == 32
            assert a["cam_names"] == list(synthetic.camera_names)
            assert a["point_features"] == POINT_COLUMNS == ("x", "y", "z", "intensity", "time_lag", "ring")
            assert a["image_size"] == (H, W)
            assert set(a["box_attributes"].tolist()) <= set(range(-1, len(ATTRIBUTE_NAMES)))


def test_collates_into_the_same_batch_layout(dm, synthetic):
    a = collate_frames([dm.train_set[0], dm.train_set[1]])
    b = collate_frames([synthetic.train_set[0], synthetic.train_set[1]])
    assert a.points.shape == b.points.shape and torch.equal(a.points_batch, b.points_batch)
    assert a.images.shape == b.images.shape and a.lidar2img.shape == b.lidar2img.shape
    assert a.cam2lidar.shape == b.cam2lidar.shape and a.depth_maps is None
    assert torch.equal(a.point_labels, b.point_labels)
    assert [x.shape for x in a.boxes] == [x.shape for x in b.boxes]
    assert a.meta[1]["sample_token"] and a.meta[1]["lidar2global"].dtype == torch.float64
    loader = dm.train_dataloader()
    batch = next(iter(loader))
    assert batch.batch_size == 1 and batch.images.shape == (1, 6, 3, H, W)


def test_sweeps_are_motion_compensated(export_root, cache_dir, synthetic):
    d = make_dm(export_root, cache_dir, sweeps=3, sweep_min_distance=0.0)
    d.setup()
    assert d.point_features == ("x", "y", "z", "intensity", "time_lag", "ring")
    first, second = d.train_set[0], d.train_set[1]  # frames 0 and 1 of scene-0061
    f0, f1 = synthetic.train_set[0], synthetic.train_set[1]
    assert first["points"].shape == (len(f0["points"]), 6)  # no earlier sweep before frame 0
    n1 = len(f1["points"])
    assert second["points"].shape == (n1 + len(f0["points"]), 6)
    torch.testing.assert_close(second["points"][:n1], f1["points"], rtol=0, atol=0)
    assert torch.all(second["points"][:n1, TIME_LAG] == 0)
    torch.testing.assert_close(second["points"][n1:, TIME_LAG], torch.full((len(f0["points"]),), 0.5), rtol=0,
                               atol=1e-6)
    # the frame-0 sweep lands where the world puts it in frame 1's LiDAR frame
    rel = torch.linalg.inv(f1["lidar2world"]) @ f0["lidar2world"]
    want = f0["points"][:, :3].double() @ rel[:3, :3].T + rel[:3, 3]
    torch.testing.assert_close(second["points"][n1:, :3].double(), want, rtol=0, atol=1e-4)
    torch.testing.assert_close(second["points"][n1:, 3], f0["points"][:, 3], rtol=0, atol=0)  # intensity
    torch.testing.assert_close(second["points"][n1:, RING], f0["points"][:, RING], rtol=0, atol=0)
    # the devkit's own accumulation agrees (points and time lags)
    from nuscenes.utils.data_classes import LidarPointCloud

    nusc = reader.load_devkit(export_root, "v1.0-mini")
    sample = nusc.get("sample", second["sample_token"])
    pc, times = LidarPointCloud.from_file_multisweep(nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=3,
                                                     min_distance=0.0)
    np.testing.assert_allclose(pc.points[:3].T, second["points"][:, :3].numpy(), atol=1e-4)
    np.testing.assert_allclose(times[0], second["points"][:, TIME_LAG].numpy(), atol=1e-6)
    np.testing.assert_allclose(pc.points[3], second["points"][:, 3].numpy())
    # sweep points are unlabelled
    assert torch.equal(second["point_labels"][:n1], f1["point_labels"])
    assert torch.all(second["point_labels"][n1:] == 0)
    # close sweep points are dropped
    d2 = make_dm(export_root, cache_dir, sweeps=2, sweep_min_distance=15.0)
    d2.setup()
    p = d2.train_set[1]["points"][n1:]
    assert len(p) < len(f0["points"]) and p.shape[1] == 6


# ----------------------------------------------------------------------------- splits / subsets / augmentation


def test_splits_and_errors(export_root, cache_dir):
    d = make_dm(export_root, cache_dir, train_split=["scene-0553"], val_split="mini_val")
    d.setup()
    assert [r["scene_name"] for r in d.train_set.records] == ["scene-0553"] * FRAMES
    assert len(d.val_set) == FRAMES
    for split, msg in ((["scene-9999"], r"scene\(s\) \['scene-9999'\] not found"),
                       ("train", "does not belong to version v1.0-mini"),
                       ("no_such_split", "not a devkit split"),
                       ([], "expected a split name or a non-empty list")):
        with pytest.raises(ValueError, match=msg) as e:
            make_dm(export_root, cache_dir, train_split=split).setup()
        assert "\n" not in str(e.value)
    # custom splits.json (devkit 1.2 convention)
    alt = copy_root(export_root, export_root.parent / "with_splits")
    (alt / "v1.0-mini" / "splits.json").write_text(json.dumps({"mine": ["scene-0061", "scene-0103"]}))
    d = make_dm(alt, alt.parent / "cache_splits", train_split="mine")
    d.setup()
    assert sorted({r["scene_name"] for r in d.train_set.records}) == ["scene-0061", "scene-0103"]


def test_label_fraction_is_fixed_nested_and_checked(export_root, cache_dir):
    def tokens(fraction, **kw):
        d = make_dm(export_root, cache_dir, label_fraction=fraction, **kw)
        d.setup()
        return {r["sample_token"] for r in d.train_set.records}

    all4, half, quarter = tokens(1.0), tokens(0.5), tokens(0.25)
    assert len(all4) == 4 and len(half) == 2 and len(quarter) == 1
    assert quarter <= half <= all4
    assert tokens(0.5, aug_seed=123) == half  # independent of the model / augmentation seed
    for bad in (0.0, 1.5, "x"):
        with pytest.raises(ValueError, match="label_fraction"):
            make_dm(export_root, cache_dir, label_fraction=bad)


def test_train_augmentation_is_seeded_per_sample_and_epoch(export_root, cache_dir):
    from unipad.data.transforms import GlobalRotScaleFlip

    d = make_dm(export_root, cache_dir, train_transforms=[GlobalRotScaleFlip()], cameras=[])
    d.setup()
    ds = d.train_set
    a, b, c = ds[(1, 0)], ds[(1, 0)], ds[(1, 1)]
    assert torch.equal(a["points"], b["points"]) and not torch.equal(a["points"], c["points"])
    assert a["aug_matrix"].shape == (4, 4) and "images" not in a
    # the sampler hands out (index, epoch) and reshuffles with the epoch
    loader = d.train_dataloader()
    items0 = list(loader.sampler)
    loader.sampler.set_epoch(3)
    items3 = list(loader.sampler)
    assert {e for _, e in items0} == {0} and {e for _, e in items3} == {3}
    assert sorted(i for i, _ in items0) == list(range(len(ds)))


def test_image_resize_option(export_root, cache_dir):
    d = make_dm(export_root, cache_dir, image_size=(16, 28))
    d.setup()
    s = d.train_set[0]
    full = make_dm(export_root, cache_dir).train_dataloader().dataset[0]
    assert d.image_size == (16, 28) and s["images"].shape == (6, 3, 16, 28)
    torch.testing.assert_close(s["intrinsics"][:, :2], full["intrinsics"][:, :2] / 2)


@pytest.mark.parametrize("size", [None, (16, 28)])
def test_calibration_only_reads_no_jpeg(export_root, cache_dir, dm, monkeypatch, size):
    from PIL import Image

    from unipad.data.nuscenes import dataset as ds_mod

    full = make_dm(export_root, cache_dir, image_size=size)
    calib = make_dm(export_root, cache_dir, image_size=size, load_images=False)
    full.setup()
    calib.setup()  # the info cache exists: setup reads no image header either
    want = [full.train_set[i] for i in range(2)]

    def no_decode(*a, **k):
        raise AssertionError("no camera image may be opened with load_images=False")

    monkeypatch.setattr(ds_mod, "read_image", no_decode)
    monkeypatch.setattr(Image, "open", no_decode)
    got = [calib.train_set[i] for i in range(2)]
    hw = size or (H, W)
    for a, b in zip(got, want):
        assert "images" not in a and "depth_maps" not in a and a["image_size"] == b["image_size"] == hw
        for k in ("intrinsics", "cam2lidar", "lidar2img"):
            assert torch.equal(a[k], b[k]), k  # exactly the full mode's calibration (and resize)
        assert torch.equal(a["points"], b["points"]) and a["cam_names"] == b["cam_names"]
    batch = next(iter(calib.val_dataloader()))
    assert batch.images is None and batch.depth_maps is None and batch.image_hw == batch.image_size == hw
    assert batch.lidar2img.shape == batch.cam2lidar.shape == (1, 6, 4, 4)
    assert calib.image_size == hw


def test_point_range_filter_after_augmentation(export_root, cache_dir):
    from unipad.data.transforms import GlobalRotScaleFlip, PointRangeFilter

    box = [-15.0, -10.0, -1.6, 25.0, 10.0, 2.0]
    aug = [GlobalRotScaleFlip()]
    cut = make_dm(export_root, cache_dir, sweeps=2, point_range=box, train_transforms=aug, cameras=[])
    raw = make_dm(export_root, cache_dir, sweeps=2, train_transforms=aug, cameras=[])
    for d in (cut, raw):
        d.setup()
    lo, hi = torch.tensor(box[:3]), torch.tensor(box[3:])
    for ours, theirs in ((cut.train_set, raw.train_set), (cut.val_set, raw.val_set)):
        for i in range(len(ours)):
            a, b = ours[(i, 1)], theirs[(i, 1)]  # same (index, epoch): the same augmentation
            assert bool(((a["points"][:, :3] >= lo) & (a["points"][:, :3] < hi)).all())
            keep = PointRangeFilter(box)({"points": b["points"].numpy()})["points"]
            assert 0 < len(a["points"]) < len(b["points"]) and torch.equal(a["points"], torch.from_numpy(keep))
            inside = ((b["points"][:, :3] >= lo) & (b["points"][:, :3] < hi)).all(1)
            assert torch.equal(a["point_labels"], b["point_labels"][inside])  # labels stay with their points
            assert torch.equal(a["num_lidar_pts"], b["num_lidar_pts"])  # the devkit's counts are kept
    batch = next(iter(cut.train_dataloader()))
    assert bool(((batch.points[:, :3] >= lo) & (batch.points[:, :3] < hi)).all())


# ----------------------------------------------------------------------------- info cache


def test_cache_is_reused_without_the_devkit_and_refused_when_foreign(export_root, cache_dir, monkeypatch, tmp_path):
    make_dm(export_root, cache_dir).setup()  # ensure the auto cache exists
    path = prepare.default_info_path(cache_dir, export_root, "v1.0-mini", prepare.DEFAULT_MAX_SWEEPS)
    assert path.is_file()

    def no_devkit(*a, **k):
        raise AssertionError("the devkit must not be loaded when the cache exists")

    monkeypatch.setattr(reader, "load_devkit", no_devkit)
    d = make_dm(export_root, cache_dir)
    d.setup()
    assert len(d.train_set) == 4
    monkeypatch.undo()

    # another data root (a second folder with the same version)
    other = tmp_path / "other"
    (other / "v1.0-mini").mkdir(parents=True)
    with pytest.raises(ValueError, match=f"info cache {path}: written for data root {export_root}, not {other}"):
        make_dm(other, cache_dir, info_cache=str(path)).setup()
    # another schema / version / too few sweeps
    obj = pickle.loads(path.read_bytes())
    for change, msg in (({"schema": 0}, f"written by schema version 0, this code reads schema {prepare.SCHEMA_VERSION}"),
                        ({"version": "v1.0-trainval"}, "written for version v1.0-trainval, not v1.0-mini"),
                        ({"max_sweeps": 2}, "holds 2 earlier sweeps per keyframe, 9 are needed")):
        bad = tmp_path / "bad.pkl"
        bad.write_bytes(pickle.dumps({"header": {**obj["header"], **change}, "records": obj["records"]}))
        with pytest.raises(ValueError, match=msg) as e:
            make_dm(export_root, cache_dir, info_cache=str(bad), sweeps=10).setup()
        assert str(bad) in str(e.value) and "\n" not in str(e.value)
    # a record with a wrong shape
    rec = dict(obj["records"][0], boxes=np.zeros((3, 7)))
    bad.write_bytes(pickle.dumps({"header": obj["header"], "records": [rec, *obj["records"][1:]]}))
    with pytest.raises(ValueError, match=r"record 0: key 'boxes' has shape \[3, 7\], expected \[-1, 9\]"):
        prepare.load_infos(bad, export_root, "v1.0-mini")
    bad.write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match="unreadable"):
        prepare.load_infos(bad, export_root, "v1.0-mini")


def test_concurrent_builds_of_one_cache_all_succeed(export_root, tmp_path, monkeypatch):
    """Jobs started together need the same missing cache: one builds it under the lock, the others load it
    (before the lock, a finishing builder removed the parts folder the others were still writing). The builders
    are threads here (``flock`` locks separate opens of the file, in one process too), each scene slowed down
    so that the builds overlap."""
    import threading
    import time

    slow = prepare._scene_part
    calls = []

    def slow_part(*a, **k):
        calls.append(1)
        time.sleep(0.3)
        return slow(*a, **k)

    monkeypatch.setattr(prepare, "_scene_part", slow_part)
    cache = tmp_path / "cache"
    results, errors = [], []

    def build():
        try:
            c = prepare.ensure_infos(export_root, "v1.0-mini", None, str(cache), prepare.DEFAULT_MAX_SWEEPS, "skip",
                                     progress=False)
            results.append(len(c.records))
        except Exception as e:  # noqa: BLE001 - any failure of a builder fails the test below
            errors.append(repr(e))

    threads = [threading.Thread(target=build) for _ in range(3)]
    for t in threads:
        t.start()
        time.sleep(0.1)
    for t in threads:
        t.join()
    assert not errors, errors
    path = prepare.default_info_path(cache, export_root, "v1.0-mini", prepare.DEFAULT_MAX_SWEEPS)
    assert path.is_file() and not Path(f"{path}.parts").exists()
    assert len(results) == 3 and results[0] > 0 and results == [results[0]] * 3
    n_scenes = len(json.loads((export_root / "v1.0-mini" / "scene.json").read_text()))
    assert len(calls) == n_scenes  # built once: the other two waited and loaded it


def test_prepare_cli_resumes_after_an_interruption(export_root, tmp_path, monkeypatch, capsys):
    out = tmp_path / "infos.pkl"
    real = prepare._scene_part
    calls: list[str] = []
    interrupt = [True]

    class Interrupted(BaseException):
        pass

    def flaky(nusc, scene, *a, **k):
        calls.append(scene["name"])
        if interrupt[0] and len(calls) == 2:
            raise Interrupted  # like Ctrl-C in the middle of the second scene
        return real(nusc, scene, *a, **k)

    monkeypatch.setattr(prepare, "_scene_part", flaky)
    with pytest.raises(Interrupted):
        prepare.main(["--root", str(export_root), "--out", str(out), "--quiet"])
    assert not out.exists() and len(list(Path(f"{out}.parts").glob("*.pkl"))) == 1
    calls.clear()
    interrupt[0] = False
    assert prepare.main(["--root", str(export_root), "--out", str(out), "--quiet"]) == 0
    assert len(calls) == 2  # the finished scene was not read again
    assert not Path(f"{out}.parts").exists() and not list(tmp_path.glob(".infos.pkl.*"))
    assert f"wrote {out}: 6 keyframes of 3 scenes, 0 bad sample(s) skipped" in capsys.readouterr().out
    monkeypatch.undo()
    cache = prepare.load_infos(out, export_root, "v1.0-mini")
    fresh = prepare.build_infos(export_root, "v1.0-mini", None, progress=False)
    assert [r["sample_token"] for r in cache.records] == [r["sample_token"] for r in fresh.records]
    np.testing.assert_array_equal(cache.records[3]["boxes"], fresh.records[3]["boxes"])
    assert cache.header["lidarseg_lut"] is not None and cache.header["scenes"] == sorted(TRAIN_NAMES + VAL_NAMES)
    assert prepare.main(["--root", str(tmp_path), "--out", str(out)]) == 2
    assert "no table folder 'v1.0-mini'" in capsys.readouterr().err


# ----------------------------------------------------------------------------- bad inputs


def _lidar_file(root: Path, scene_index: int = 0, frame: int = 1) -> Path:
    return sorted((root / "samples" / "LIDAR_TOP").glob(f"syn-0-{scene_index:05d}__*.pcd.bin"))[frame]


def _cam_file(root: Path, cam: str = "CAM_BACK", scene_index: int = 0, frame: int = 0) -> Path:
    return sorted((root / "samples" / cam).glob(f"syn-0-{scene_index:05d}__*.jpg"))[frame]


def one_line_error(fn, match: str) -> str:
    with pytest.raises(ValueError, match=match) as e:
        fn()
    assert "\n" not in str(e.value)
    return str(e.value)


def test_bad_files_give_one_line_errors(export_root, tmp_path):
    root = copy_root(export_root, tmp_path / "root")
    lidar = _lidar_file(root)
    data = lidar.read_bytes()
    lidar.write_bytes(data[:-7])
    msg = one_line_error(lambda: make_dm(root, tmp_path / "c1").setup(), "truncated LiDAR file")
    assert str(lidar) in msg and "multiple of 20" in msg
    lidar.write_bytes(b"")
    assert str(lidar) in one_line_error(lambda: make_dm(root, tmp_path / "c2").setup(), "empty LiDAR file")
    lidar.write_bytes(data)

    cam = _cam_file(root)
    jpg = cam.read_bytes()
    cam.unlink()
    assert str(cam) in one_line_error(lambda: make_dm(root, tmp_path / "c3").setup(), "missing camera image")
    cam.write_bytes(b"garbage")
    assert str(cam) in one_line_error(lambda: make_dm(root, tmp_path / "c4").setup(), "unreadable image")
    cam.write_bytes(jpg[: len(jpg) // 2])
    assert str(cam) in one_line_error(lambda: make_dm(root, tmp_path / "c5").setup(), "truncated JPEG")
    cv2.imwrite(str(cam), np.zeros((H // 2, W // 2, 3), np.uint8))
    one_line_error(lambda: make_dm(root, tmp_path / "c6").setup(), f"image is {W // 2}x{H // 2}, sample_data says "
                                                                  f"width x height = {W}x{H}")
    cam.write_bytes(jpg)

    # singular / wrong-shaped calibration
    calib_path = root / "v1.0-mini" / "calibrated_sensor.json"
    calib = json.loads(calib_path.read_text())
    cam_row = next(c for c in calib if c["camera_intrinsic"])
    for value, msg in (([[0, 0, 0], [0, 0, 0], [0, 0, 1]], "is singular"), ([[1, 0], [0, 1]], "expected a finite 3x3")):
        bad = [dict(c, camera_intrinsic=value) if c["token"] == cam_row["token"] else c for c in calib]
        calib_path.write_text(json.dumps(bad))
        err = one_line_error(lambda: make_dm(root, tmp_path / "c7").setup(), msg)
        assert "calibrated_sensor.json" in err and cam_row["token"] in err
        shutil.rmtree(tmp_path / "c7")
    bad = [dict(c, rotation=[0, 0, 0, 0]) if c["token"] == cam_row["token"] else c for c in calib]
    calib_path.write_text(json.dumps(bad))
    one_line_error(lambda: make_dm(root, tmp_path / "c8").setup(), "has norm 0, expected a unit quaternion")
    calib_path.write_text(json.dumps(calib))

    # data root without the version folder
    one_line_error(lambda: make_dm(root, tmp_path / "c9", version="v1.0-trainval"),
                   r"no table folder 'v1.0-trainval' for data.version=v1.0-trainval \(found: v1.0-mini\)")
    one_line_error(lambda: make_dm(tmp_path / "nowhere", tmp_path / "c9"), "not a folder")
    one_line_error(lambda: make_dm(root, tmp_path / "c9", on_bad_sample="ignore"), "on_bad_sample")
    one_line_error(lambda: make_dm(root, tmp_path / "c9", point_range=[0, 0, 0, 1, 1]),
                   r"^data.point_range=\[0, 0, 0, 1, 1\]: expected \(x0, y0, z0, x1, y1, z1\)")


def test_skip_mode_logs_and_lists_bad_samples(export_root, tmp_path, caplog):
    root = copy_root(export_root, tmp_path / "root")
    lidar = _lidar_file(root, scene_index=1, frame=0)
    lidar.write_bytes(lidar.read_bytes()[:-3])
    cam = _cam_file(root, scene_index=10_000, frame=1)
    cam.unlink()
    with caplog.at_level(logging.WARNING, logger="unipad"):
        d = make_dm(root, tmp_path / "cache", on_bad_sample="skip")
        d.setup()
    assert len(d.train_set) == 3 and len(d.val_set) == 1
    assert {b["scene_name"] for b in d.skipped} == {"scene-0553", "scene-0103"}
    text = caplog.text
    assert "skipped 1 bad sample(s)" in text and str(lidar) in text and str(cam) in text
    # the list is in the cache, and error mode on that cache names the file
    cache = prepare.load_infos(d.infos.path, root, "v1.0-mini")
    assert len(cache.bad_samples) == 2 and any(str(lidar) in p for b in cache.bad_samples for p in b["problems"])
    msg = one_line_error(lambda: make_dm(root, tmp_path / "cache", on_bad_sample="error").setup(),
                         "truncated LiDAR file")
    assert str(lidar) in msg and "on_bad_sample=skip" in msg
    # the bad keyframe is also an earlier sweep of the next keyframe: dropped from its sweep list, listed
    second = d.train_set.records[2]  # scene-0553 frame 1 (its frame 0 is the bad one)
    assert second["scene_name"] == "scene-0553" and second["frame"] == 1 and second["sweeps"] == []
    assert [b["sample_token"] for b in cache.bad_sweeps] == [second["sample_token"]]
    with caplog.at_level(logging.WARNING, logger="unipad"):
        s = make_dm(root, tmp_path / "cache", on_bad_sample="skip", sweeps=2)
        s.setup()
    assert "1 bad sweep(s) left out" in caplog.text and len(s.train_set) == 3


def test_lazy_checks_at_load(export_root, tmp_path, caplog):
    root = copy_root(export_root, tmp_path / "root")
    d = make_dm(root, tmp_path / "cache")
    d.setup()
    lidar = root / d.train_set.records[1]["lidar_path"]
    lidar.write_bytes(lidar.read_bytes()[:-4])  # damaged after the cache was built
    with pytest.raises(BadSampleError, match="expected a non-empty multiple of 20") as e:
        d.train_set[1]
    assert str(lidar) in str(e.value)
    cam = root / d.train_set.records[2]["cams"]["CAM_FRONT"]["path"]
    cam.write_bytes(cam.read_bytes()[:200])
    with pytest.raises(BadSampleError, match="unreadable image"):
        d.train_set[2]
    s = make_dm(root, tmp_path / "cache", on_bad_sample="skip")
    s.setup()
    with caplog.at_level(logging.WARNING, logger="unipad"):
        got = s.train_set[1]
    assert got["sample_token"] == s.train_set.records[3]["sample_token"]  # 1 and 2 are bad: the next good one
    assert "skipping bad sample" in caplog.text and str(lidar) in caplog.text and len(s.train_set.skipped) == 2


# ----------------------------------------------------------------------------- pre-training smoke run


@pytest.mark.slow
def test_pretrain_smoke_on_nuscenes(export_root, tmp_path):
    from tests.conftest import compose_config
    from unipad.app.run import train

    # preset=test's data sizes for this source come from conf/preset/test/data_nuscenes.yaml
    cfg = compose_config(["preset=test", "data=nuscenes", f"data.root={export_root}",
                          f"data.cache_dir={tmp_path / 'cache'}", "data.train_split=[scene-0061]",
                          "logger=none", "callbacks.render_maps=null"], run_dir=tmp_path / "run")
    metrics = train(cfg)
    assert np.isfinite(metrics["train/loss_depth"]) and np.isfinite(metrics["val/loss_depth"])
    assert (tmp_path / "run" / "pretrained.pt").is_file()
