"""The LiDAR segmentation picture: class colours where the points are, the legend, the error panel, scores."""
from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest

from unipad.data.classes import LIDARSEG_CLASSES, LIDARSEG_PALETTE, SEG_INDEX
from unipad.plotting import segmentation as P

CAR, TRUCK, VEG, BUS = SEG_INDEX["car"], SEG_INDEX["truck"], SEG_INDEX["vegetation"], SEG_INDEX["bus"]
RANGE = (-20.0, -20.0, 20.0, 20.0)


def blob(cx: float, cy: float, n: int = 400) -> np.ndarray:
    """A dense 1.2 m square of points around (cx, cy): its centre pixel is covered by markers of one colour."""
    g = np.linspace(-0.6, 0.6, int(np.sqrt(n)))
    x, y = np.meshgrid(g, g)
    return np.c_[x.ravel() + cx, y.ravel() + cy, np.zeros(x.size)]


@pytest.fixture(scope="module")
def scene():
    """Blob A at (-10, 10): predicted car, truly truck. Blob B at (10, -10): vegetation, right. Blob C at
    (10, 10): ignore ground truth, predicted car. Plus points outside the view."""
    a, b, c = blob(-10, 10), blob(10, -10), blob(10, 10)
    far = np.array([[100.0, 0, 0], [0, -300, 0]])
    xyz = np.concatenate([a, b, c, far])
    pred = np.r_[np.full(len(a), CAR), np.full(len(b), VEG), np.full(len(c), CAR), [VEG, VEG]]
    gt = np.r_[np.full(len(a), TRUCK), np.full(len(b), VEG), np.zeros(len(c), int), [VEG, VEG]]
    return xyz, pred, gt


def pixel(img: np.ndarray, panel: int, n_panels: int, x: float, y: float) -> tuple[int, ...]:
    """RGB at the metric point (x, y) of a panel (layout of ``P._layout``, DPI pixels per inch)."""
    (_, fh), rects = P._layout(n_panels, RANGE)
    left, bottom, w, h = rects[panel]
    col = (left + (x - RANGE[0]) / (RANGE[2] - RANGE[0]) * w) * P.DPI
    row = (fh - bottom - (y - RANGE[1]) / (RANGE[3] - RANGE[1]) * h) * P.DPI
    return tuple(int(v) for v in img[int(row), int(col)])


def test_three_panels_colour_the_points(scene, tmp_path):
    xyz, pred, gt = scene
    path = tmp_path / "sub" / "seg.png"
    img = P.segmentation_picture(path, xyz, pred, gt, RANGE, title="syn-0-00001 frame 1")
    (fw, fh), _ = P._layout(3, RANGE)
    assert img.dtype == np.uint8 and img.shape == (round(fh * P.DPI), round(fw * P.DPI), 3)
    on_disk = np.round(mpimg.imread(path)[..., :3] * 255).astype(np.uint8)
    np.testing.assert_array_equal(on_disk, img)  # the file is the returned picture
    assert [p.name for p in path.parent.iterdir()] == ["seg.png"]  # no temp file left
    pal = LIDARSEG_PALETTE
    # panel 0: predictions, panel 1: ground truth, panel 2: errors
    assert [pixel(img, i, 3, -10, 10) for i in range(3)] == [pal[CAR], pal[TRUCK], P.WRONG_RGB]
    assert [pixel(img, i, 3, 10, -10) for i in range(3)] == [pal[VEG], pal[VEG], P.RIGHT_RGB]
    assert [pixel(img, i, 3, 10, 10) for i in range(3)] == [pal[CAR], pal[0], pal[0]]  # ignore: grey
    assert all(pixel(img, i, 3, -10, -10) == (255, 255, 255) for i in range(3))  # no points there
    # the legend: every label's colour is in the picture, also of classes no point has (bus)
    for colour in LIDARSEG_PALETTE:
        assert (img == colour).all(axis=-1).sum() >= 20, colour
    assert (img == pal[BUS]).all(axis=-1).sum() >= 20


def test_prediction_only(scene, tmp_path):
    xyz, pred, _ = scene
    img = P.segmentation_picture(tmp_path / "p.png", xyz, pred, None, RANGE)
    (fw, _), _ = P._layout(1, RANGE)
    assert img.shape[1] == round(fw * P.DPI)
    assert pixel(img, 0, 1, -10, 10) == LIDARSEG_PALETTE[CAR]
    assert pixel(img, 0, 1, 10, 10) == LIDARSEG_PALETTE[CAR]
    # torch tensors and empty clouds are fine too
    torch = pytest.importorskip("torch")
    P.segmentation_picture(tmp_path / "t.png", torch.from_numpy(xyz), torch.from_numpy(pred), None, RANGE)
    P.segmentation_picture(tmp_path / "e.png", np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int), RANGE)


def test_frame_scores_known_answer():
    gt = np.array([0, 1, 1, 2, 2, 3])
    pred = np.array([5, 1, 2, 2, 2, 3])
    acc, miou = P.frame_scores(pred, gt)  # the ignore point is left out: 4 of 5 right
    assert acc == pytest.approx(0.8)
    # IoU: class 1: 1 / 2, class 2: 2 / 3, class 3: 1 / 1 (class 5 is not predicted on a valid point)
    assert miou == pytest.approx((0.5 + 2 / 3 + 1.0) / 3)
    assert np.isnan(P.frame_scores(np.array([1]), np.array([0]))[0])


def test_bad_input(scene, tmp_path):
    xyz, pred, gt = scene
    cases = [
        ((xyz[:, 0], pred, gt, RANGE), "points_xyz: expected"),
        ((xyz, pred[:-1], gt, RANGE), rf"pred: expected an integer \[{len(xyz)}\]"),
        ((xyz, pred.astype(float), gt, RANGE), "pred: expected an integer"),
        ((xyz, pred, gt + len(LIDARSEG_CLASSES), RANGE), "gt: expected lidarseg labels in 0..16"),
        ((xyz, pred, gt, (0, 0, -1, 1)), "xy_range=.*expected"),
    ]
    for args, msg in cases:
        with pytest.raises(ValueError, match=msg):
            P.segmentation_picture(tmp_path / "x.png", *args)
    assert not (tmp_path / "x.png").exists()
