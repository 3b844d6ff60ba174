"""GT-paste with image crops (official ``UnifiedObjectSample(sample_2d=True, sample_method="depth",
modify_points=False)``): the patch stored per object, where it lands, depth order, points untouched."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.unit.data.fake_frames import FakeFrames
from unipad.augment.gt_database import ObjectPaste, build_gt_database, load_gt_database
from unipad.data.classes import DETECTION_CLASSES

CAR, PED, BARRIER = (DETECTION_CLASSES.index(n) for n in ("car", "pedestrian", "barrier"))
H, W = 60, 80


def lidar2img(f=40.0, cx=40.0, cy=30.0) -> np.ndarray:
    """[4, 4] of a camera looking along LiDAR +x (OpenCV: x right = -y, y down = -z, z forward = +x)."""
    k4 = np.eye(4)
    k4[:3, :3] = [[f, 0, cx], [0, f, cy], [0, 0, 1]]
    l2c = np.eye(4)
    l2c[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    return k4 @ l2c


def _cloud(centre, n=8, seed=0):
    rng = np.random.default_rng(seed)
    xyz = np.asarray(centre) + rng.uniform(-0.3, 0.3, (n, 3))
    return np.c_[xyz, np.full(n, 9.0), np.zeros(n), np.zeros(n)].astype(np.float32)


def _pattern(seed):
    return np.random.default_rng(seed).integers(0, 256, (1, 3, H, W), dtype=np.uint8)


class Frames(FakeFrames):
    """Synthetic-like frames with one camera (``cameras``, ``load_images``)."""

    def __init__(self, frames, load_images=True):
        super().__init__(frames, tag="img")
        self.load_images, self.cameras = load_images, ["CAM_FRONT"]


def frame(boxes, labels, image, l2i=None):
    boxes = np.asarray(boxes, float).reshape(-1, 9)
    pts = np.concatenate([_cloud(b[:3], seed=i) for i, b in enumerate(boxes)] + [_cloud((-30, 0, 0), 3)])
    l2i = lidar2img() if l2i is None else l2i
    return {"points": pts, "boxes": boxes, "box_labels": np.asarray(labels), "images": image,
            "lidar2img": np.asarray(l2i, np.float64).reshape(-1, 4, 4), "image_size": (H, W)}


# a car 10 m ahead (4 x 4 x 4 m): corners project to u, v in 40 +- 80/9 -> 2D box x 31..48, y 21..38 (17 x 17)
CAR_BOX = [10, 0, 0, 2, 4, 4, 0, 0, 0]
CAR_XYXY = (31, 21, 48, 38)
# a pedestrian 6 m ahead, left (1 x 2 x 3 m): u 21.8..36.9, v 19.1..40.9 -> x 21..36, y 19..40; nearer than the car
PED_BOX = [6, 1.5, 0, 1, 2, 3, 0, 0, 0]
PED_XYXY = (21, 19, 36, 40)


@pytest.fixture
def db(tmp_path):
    frames = [frame([CAR_BOX], [CAR], _pattern(1)), frame([PED_BOX], [PED], _pattern(2))]
    return Frames(frames), build_gt_database(Frames(frames), cache_dir=tmp_path, crops=True)


def _crop(image, xyxy):
    x0, y0, x1, y1 = xyxy
    return image[0, :, y0:y1, x0:x1].transpose(1, 2, 0)


def test_database_holds_the_patch_of_the_projected_box(db):
    ds, gdb = db
    assert gdb.has_crops and gdb.key["crops"] == {"cameras": ["CAM_FRONT"], "min_size": 10}
    assert gdb.crop_box.tolist() == [list(CAR_XYXY), list(PED_XYXY)] and gdb.crop_camera.tolist() == [0, 0]
    np.testing.assert_array_equal(gdb.crop(0), _crop(ds.frames[0]["images"], CAR_XYXY))
    np.testing.assert_array_equal(gdb.crop(1), _crop(ds.frames[1]["images"], PED_XYXY))
    assert gdb.crops_path.is_file() and gdb.crops_path.stat().st_size == gdb.crop_offsets[-1]


def test_database_keeps_the_largest_patch_over_the_cameras(tmp_path):
    # cameras 0 / 2 see the car cut by the image border (13 px wide), camera 1 whole (17 px): camera 1 is kept
    cams = np.stack([lidar2img(cx=5.0), lidar2img(), lidar2img(cx=75.0)])
    image = np.concatenate([_pattern(3), _pattern(4), _pattern(5)])
    ds = Frames([frame([CAR_BOX], [CAR], image, cams)])
    ds.cameras = ["A", "B", "C"]
    gdb = build_gt_database(ds, cache_dir=tmp_path, crops=True)
    assert gdb.crop_camera.tolist() == [1] and gdb.crop_box.tolist() == [list(CAR_XYXY)]
    np.testing.assert_array_equal(gdb.crop(0), _crop(image[1:2], CAR_XYXY))


def _paste(gdb, groups, tmp_path, sample_2d=True):
    paste = ObjectPaste(groups, cache_dir=str(tmp_path), sample_2d=sample_2d)
    paste.use(gdb)  # sample_2d=False: the LiDAR-only transform on the same objects
    return paste


def test_the_patch_lands_at_the_projected_box_and_points_are_untouched(db, tmp_path):
    ds, gdb = db
    target = frame(np.zeros((0, 9)), [], np.zeros((1, 3, H, W), np.uint8))
    out = _paste(gdb, {"car": 1}, tmp_path)(target, np.random.default_rng(0))
    want = np.zeros((H, W, 3), np.uint8)
    x0, y0, x1, y1 = CAR_XYXY
    want[y0:y1, x0:x1] = _crop(ds.frames[0]["images"], CAR_XYXY)  # same rig: unscaled, where it was cut
    np.testing.assert_array_equal(out["images"][0].transpose(1, 2, 0), want)
    lidar = _paste(gdb, {"car": 1}, tmp_path, sample_2d=False)(target, np.random.default_rng(0))
    assert "images" in lidar and not lidar["images"].any()  # the LiDAR-only paste leaves the images
    for k in ("points", "boxes", "box_labels"):  # modify_points=False: the image paste changes no point
        np.testing.assert_array_equal(out[k], lidar[k])
    assert not target["images"].any()  # input untouched


def test_nearer_objects_cover_farther_ones(db, tmp_path):
    ds, gdb = db
    # the frame's own barrier 5 m ahead on the right covers part of the car's box: its pixels stay on top
    own = [5, -1.5, 0, 1, 1, 1, 0, 0, 0]  # u 40 + 40 * (1..2) / (4.5..5.5) -> x 47..57, v 30 +- 4.4 -> y 25..34
    image = np.full((1, 3, H, W), 7, np.uint8)
    target = frame([own], [BARRIER], image)
    # pedestrian drawn first, then the car: pasted by depth, not by draw order
    out = _paste(gdb, {"pedestrian": 1, "car": 1}, tmp_path)(target, np.random.default_rng(0))
    assert out["box_labels"].tolist() == [BARRIER, PED, CAR]
    got = out["images"][0].transpose(1, 2, 0)
    car, ped = _crop(ds.frames[0]["images"], CAR_XYXY), _crop(ds.frames[1]["images"], PED_XYXY)
    want = np.full((H, W, 3), 7, np.uint8)
    want[21:38, 31:48] = car
    want[19:40, 21:36] = ped  # the pedestrian (6 m) over the car (10 m) in columns 31..35
    want[25:34, 47:57] = 7  # the frame's barrier (5 m) keeps its own pixels over the car's column 47
    np.testing.assert_array_equal(got, want)
    assert (got[25:34, 47] == 7).all() and (got[25:34, 46] == car[4:13, 15]).all()


def test_another_calibration_stretches_the_patch_to_its_box(db, tmp_path):
    ds, gdb = db
    # focal length doubled: the car projects to u, v in 40 +- 160/9 -> x 22..57, y 12..47 (35 x 35)
    target = frame(np.zeros((0, 9)), [], np.zeros((1, 3, H, W), np.float32), lidar2img(f=80.0))
    out = _paste(gdb, {"car": 1}, tmp_path)(target, np.random.default_rng(0))
    want = cv2.resize(_crop(ds.frames[0]["images"], CAR_XYXY), (35, 35), interpolation=cv2.INTER_LINEAR)
    got = out["images"][0].transpose(1, 2, 0)
    assert out["images"].dtype == np.float32  # float images in [0, 1] get the patch / 255
    np.testing.assert_allclose(got[12:47, 22:57], want / 255.0, atol=1e-6)
    got[12:47, 22:57] = 0
    assert not got.any()


def test_image_paste_refuses_a_lidar_only_database_or_data(tmp_path, db):
    ds, _ = db
    lidar_db = build_gt_database(ds, cache_dir=tmp_path / "l")
    with pytest.raises(ValueError, match=r"^ObjectPaste\(sample_2d=True\): GT database .* built without image crops"):
        ObjectPaste(cache_dir=str(tmp_path), sample_2d=True).use(lidar_db)
    with pytest.raises(ValueError, match=r"gt_database-.*npz: GT database built without image crops \(LiDAR only\)"):
        ObjectPaste(database=str(lidar_db.path), sample_2d=True).attach(ds)
    with pytest.raises(ValueError, match=r"^ObjectPaste\(sample_2d=True\): the training set loads no camera images"):
        ObjectPaste(cache_dir=str(tmp_path), sample_2d=True).attach(Frames(ds.frames, load_images=False))
    paste = _paste(load_gt_database(build_gt_database(ds, cache_dir=tmp_path, crops=True).path), {"car": 1}, tmp_path)
    with pytest.raises(ValueError, match=r"^ObjectPaste\(sample_2d=True\): the sample has no 'images'"):
        paste({"points": _cloud((-30, 0, 0)), "boxes": np.zeros((0, 9)), "box_labels": np.zeros(0, int)},
              np.random.default_rng(0))


def test_a_missing_crop_file_is_refused(db):
    _, gdb = db
    gdb.crops_path.unlink()
    with pytest.raises(ValueError, match=r"\.crops: image crops of GT database .* missing, expected \d+ bytes"):
        load_gt_database(gdb.path)
