"""GT-paste: the object database (built once, atomic, keyed) and the paste transform (collisions, removed points)."""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from unipad.augment import gt_database as gdb
from unipad.data.classes import DETECTION_CLASSES
from unipad.augment.gt_database import ObjectPaste, build_gt_database
from unipad.data.transforms import Compose

from tests.unit.data.fake_frames import FakeFrames

CAR, PED = DETECTION_CLASSES.index("car"), DETECTION_CLASSES.index("pedestrian")


def _cloud(centre, n, half=(0.4, 0.4, 0.4), seed=0):
    """n points [n, 6] uniformly inside a cube around ``centre`` (x, y, z, intensity, time_lag, ring)."""
    rng = np.random.default_rng(seed)
    xyz = np.asarray(centre) + rng.uniform(-1, 1, (n, 3)) * np.asarray(half)
    return np.c_[xyz, np.full(n, 9.0), np.zeros(n), np.arange(n) % 32].astype(np.float32)


Frames = FakeFrames


def _frames():
    # frame 0: a car with 8 points, a pedestrian with 3 (< 5: left out); frame 1: a car with 6 points
    f0 = {"points": np.concatenate([_cloud((10, 0, 0), 8), _cloud((-10, 5, 0), 3, seed=1), _cloud((0, -20, 0), 4)]),
          "boxes": np.array([[10, 0, 0, 4, 2, 1.5, 0.3, 1, 0], [-10, 5, 0, 1, 1, 1.8, 0, 0, 0]], float),
          "box_labels": np.array([CAR, PED]), "box_attributes": np.array([2, 5]),
          "box_velocity_valid": np.array([True, False])}
    f1 = {"points": _cloud((3, 3, 0), 6, seed=2), "boxes": np.array([[3, 3, 0, 4, 2, 1.5, 0, 0, 0]], float),
          "box_labels": np.array([CAR]), "box_attributes": np.array([1]), "box_velocity_valid": np.array([True])}
    return [f0, f1]


def test_database_holds_objects_with_enough_points_relative_to_their_centre(tmp_path):
    ds = Frames(_frames())
    db = build_gt_database(ds, cache_dir=tmp_path)
    assert len(db) == 2 and db.labels.tolist() == [CAR, CAR] and db.counts()["pedestrian"] == 0
    assert np.diff(db.offsets).tolist() == [8, 6] and db.attributes.tolist() == [2, 1]
    np.testing.assert_allclose(db.object_points(0), ds.frames[0]["points"][:8], atol=1e-5)
    np.testing.assert_allclose(db.points[:8, :3].mean(0), ds.frames[0]["points"][:8, :3].mean(0) - [10, 0, 0], atol=1e-5)
    assert db.path.parent == tmp_path and db.path.name.startswith("gt_database-")
    assert db.key["min_points"] == 5 and db.key["data"]["frames"] == 2


def test_database_is_built_once_and_keyed_by_settings_and_data(tmp_path, monkeypatch):
    ds = Frames(_frames())
    first = build_gt_database(ds, cache_dir=tmp_path)
    stamp = first.path.stat().st_mtime_ns
    monkeypatch.setattr(gdb, "_write", lambda *a: pytest.fail("rebuilt an existing database"))
    assert build_gt_database(ds, cache_dir=tmp_path).path == first.path
    assert first.path.stat().st_mtime_ns == stamp
    monkeypatch.undo()
    other = build_gt_database(ds, cache_dir=tmp_path, min_points=3)  # another setting: another file
    assert other.path != first.path and len(other) == 3
    moved = build_gt_database(Frames(_frames(), tag="b"), cache_dir=tmp_path)  # other frames: another file
    assert moved.path not in (first.path, other.path)
    with pytest.raises(ValueError, match=r"gt_database-.*npz: GT database built for other data or settings: "
                                         r"min_points=5 \(expected 3\)"):
        build_gt_database(ds, out_path=first.path, min_points=3)


def test_database_write_is_atomic(tmp_path, monkeypatch):
    def broken(path, **arrays):
        Path(path).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(gdb.np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        build_gt_database(Frames(_frames()), out_path=tmp_path / "db.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["db.npz.lock"]  # no file, no temp file left


def test_two_builders_of_the_same_database_write_it_once(tmp_path, monkeypatch):
    calls, real = [], gdb._write

    def slow(*a):
        calls.append(1)
        threading.Event().wait(0.2)  # the other builder arrives while this one writes
        real(*a)

    monkeypatch.setattr(gdb, "_write", slow)
    out: list = []
    threads = [threading.Thread(target=lambda: out.append(build_gt_database(Frames(_frames()), cache_dir=tmp_path)))
               for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1 and len(out) == 2 and out[0].path == out[1].path and len(out[1]) == 2


def _paste_db(tmp_path):
    """Objects: car 0 on the frame's own car, car 1 free at (20, 0), pedestrian 2 inside car 1's footprint,
    pedestrian 3 free at (0, 20)."""
    frames = [{"points": np.concatenate([_cloud(c, 6, seed=i) for i, c in enumerate(centres)]),
               "boxes": np.array([[*c, *size, 0, 0, 0] for c, size in zip(centres, sizes)], float),
               "box_labels": np.array(labels)}
              for centres, sizes, labels in [
                  ([(0, 0, 0), (20, 0, 0)], [(4, 2, 1.5), (4, 2, 1.5)], [CAR, CAR]),
                  ([(20.5, 0.5, 0), (0, 20, 0)], [(1, 1, 1.8), (1, 1, 1.8)], [PED, PED])]]
    return build_gt_database(Frames(frames), cache_dir=tmp_path)


def test_paste_rejects_collisions_and_replaces_the_points_inside_pasted_boxes(tmp_path):
    paste = ObjectPaste({"car": 3, "pedestrian": 2}, cache_dir=str(tmp_path))
    paste.use(_paste_db(tmp_path))
    scene_pts = np.concatenate([_cloud((0.5, 0, 0), 5, seed=7), _cloud((20, 0, 0), 4, seed=8),
                                _cloud((-30, 0, 0), 3, seed=9)])  # 4 points where car 1 will land
    sample = {"points": scene_pts, "boxes": np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]]),
              "box_labels": np.array([CAR]), "num_lidar_pts": np.array([5]), "box_tokens": ["t0"],
              "point_labels": np.arange(12)}
    out = paste(sample, np.random.default_rng(0))
    # car: 2 wanted, car 0 collides with the frame's car; pedestrian: 2 wanted, ped 2 overlaps the pasted car 1
    assert out["box_labels"].tolist() == [CAR, CAR, PED]
    np.testing.assert_allclose(out["boxes"][1:, :2], [[20, 0], [0, 20]])
    assert out["num_lidar_pts"].tolist() == [5, 6, 6] and out["box_tokens"] == ["t0", "", ""]
    # the scene's 4 points inside the pasted car are gone, the objects' 12 points appended
    assert len(out["points"]) == 12 - 4 + 12
    np.testing.assert_array_equal(out["points"][:8], np.concatenate([scene_pts[:5], scene_pts[9:]]))
    assert out["point_labels"].tolist() == [0, 1, 2, 3, 4, 9, 10, 11] + [0] * 12
    assert len(sample["points"]) == 12 and len(sample["boxes"]) == 1  # input untouched


def test_paste_fills_up_to_the_target_count_only(tmp_path):
    paste = ObjectPaste({"car": 1, "pedestrian": 0}, cache_dir=str(tmp_path))
    paste.use(_paste_db(tmp_path))
    sample = {"points": _cloud((-30, 0, 0), 3), "boxes": np.array([[5.0, 5.0, 0, 4, 2, 1.5, 0, 0, 0]]),
              "box_labels": np.array([CAR])}
    out = paste(sample, np.random.default_rng(1))
    assert out["box_labels"].tolist() == [CAR]  # the frame already has its one car
    with pytest.raises(ValueError, match="unknown class"):
        ObjectPaste({"lorry": 1}, cache_dir=str(tmp_path))


def test_the_data_module_attaches_the_database_to_the_train_set(tmp_path):
    from unipad.augment.gt_database import attach_object_paste

    ds = Frames(_frames())
    paste = ObjectPaste(cache_dir=str(tmp_path))
    ds.transform = Compose([paste])
    (db,) = attach_object_paste(ds)
    assert paste.db is db and len(db) == 2
    with pytest.raises(ValueError, match="no database attached"):
        ObjectPaste(cache_dir=str(tmp_path))(dict(_frames()[0]), np.random.default_rng(0))


def test_attach_steps_reaches_the_steps_behind_subsets_and_balancing():
    from torch.utils.data import Subset

    from unipad.data.transforms import Compose, attach_steps

    class Step:
        def __init__(self):
            self.seen = []

        def attach(self, dataset):
            self.seen.append(dataset)
            return "db"

        def __call__(self, sample, rng=None):
            return sample

    class Base(list):
        pass

    step, plain = Step(), (lambda sample, rng=None: sample)
    base = Base(range(4))
    base.transform = Compose([plain, step])
    wrapped = type("Balanced", (), {"balanced_dataset": Subset(base, [0, 2])})()
    assert attach_steps(wrapped) == ["db"] and step.seen == [wrapped]
    assert attach_steps(Base(range(2))) == []  # no transform: nothing to attach
