"""Known-answer tests of the per-sample transforms (float64 numerics)."""
from __future__ import annotations

import numpy as np
import pytest

from unipad.data.synthetic.sensors import CameraRig
from unipad.data.transforms import (
    Compose,
    GlobalRotScaleFlip,
    ImageCrop,
    ImageResize,
    PhotoMetricDistortion,
    PointRangeFilter,
    ViewDistortion,
    box_corners,
)

H, W = 32, 56


def rig_sample(n_points: int = 200, seed: int = 0) -> dict:
    """A sample with the synthetic rig's cameras and points that every camera sees in front of it."""
    rig = CameraRig.make((H, W), 70.0, 110.0)
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-20, 20, (n_points, 2)), rng.uniform(-1.5, 2.0, n_points), rng.uniform(0, 255, n_points),
                rng.integers(0, 32, n_points)]
    boxes = np.array([[5.0, 2.0, -0.9, 4.5, 1.9, 1.6, 0.4, 3.0, -1.0],
                      [-8.0, -3.0, -1.0, 0.6, 0.7, 1.8, -2.9, 0.5, 0.2]])
    return {
        "points": pts.astype(np.float64),
        "point_labels": rng.integers(0, 17, n_points),
        "images": rng.integers(0, 256, (6, 3, H, W)).astype(np.uint8),
        "depth_maps": rng.uniform(1, 50, (6, H, W)),
        "intrinsics": rig.intrinsics.astype(np.float64),
        "cam2lidar": rig.cam2lidar.astype(np.float64),
        "lidar2img": rig.lidar2img.astype(np.float64),
        "boxes": boxes,
        "box_labels": np.array([0, 5]),
    }


def project(l2i: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(uv [N, P, 2], z [N, P]) of points [P, 3] through lidar2img [N, 4, 4]."""
    h = np.c_[xyz, np.ones(len(xyz))]
    q = np.einsum("nij,pj->npi", l2i, h)
    return q[..., :2] / q[..., 2:3], q[..., 2]


@pytest.mark.parametrize("flip_x,flip_y", [(False, False), (True, False), (False, True), (True, True)])
def test_rot_scale_flip_keeps_projections(flip_x, flip_y):
    s = rig_sample()
    aug = GlobalRotScaleFlip()
    theta, scale = 0.31, 1.04
    out = aug.apply(s, theta, scale, flip_x, flip_y)
    m = aug.matrix(theta, scale, flip_x, flip_y)
    np.testing.assert_allclose(out["points"][:, :3], s["points"][:, :3] @ m.T, atol=1e-12)
    np.testing.assert_array_equal(out["points"][:, 3:], s["points"][:, 3:])
    # a point lands on the same pixel after transforming the point and the extrinsics; its depth scales
    uv0, z0 = project(s["lidar2img"], s["points"][:, :3])
    uv1, z1 = project(out["lidar2img"], out["points"][:, :3])
    np.testing.assert_allclose(uv1, uv0, atol=1e-9)
    np.testing.assert_allclose(z1, z0 * scale, atol=1e-9)
    # lidar2img stays = K4 inv(cam2lidar); cam2lidar's rotation stays orthonormal, det = -1 per mirror
    k4 = np.tile(np.eye(4), (6, 1, 1))
    k4[:, :3, :3] = out["intrinsics"]
    np.testing.assert_allclose(out["lidar2img"], k4 @ np.linalg.inv(out["cam2lidar"]), atol=1e-9)
    r = out["cam2lidar"][:, :3, :3]
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.tile(np.eye(3), (6, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), (-1.0) ** (flip_x + flip_y), atol=1e-12)
    # camera centres move with the points
    np.testing.assert_allclose(out["cam2lidar"][:, :3, 3], s["cam2lidar"][:, :3, 3] @ m.T, atol=1e-12)
    np.testing.assert_allclose(out["depth_maps"], s["depth_maps"] * scale)
    np.testing.assert_allclose(out["aug_matrix"][:3, :3], m)
    # the input dict is untouched
    np.testing.assert_array_equal(s["points"], rig_sample()["points"])


@pytest.mark.parametrize("flip_x,flip_y", [(False, False), (True, False), (False, True), (True, True)])
def test_box_corners_rotate_with_points(flip_x, flip_y):
    s = rig_sample()
    aug = GlobalRotScaleFlip()
    theta, scale = -0.27, 0.96
    out = aug.apply(s, theta, scale, flip_x, flip_y)
    m = aug.matrix(theta, scale, flip_x, flip_y)
    want = box_corners(s["boxes"]) @ m.T
    got = box_corners(out["boxes"])
    for a, b in zip(got, want):  # a mirror permutes the corners: compare as sets
        np.testing.assert_allclose(a[np.lexsort(a.T)], b[np.lexsort(b.T)], atol=1e-9)
    np.testing.assert_allclose(out["boxes"][:, 3:6], s["boxes"][:, 3:6] * scale)
    np.testing.assert_allclose(out["boxes"][:, 7:9], s["boxes"][:, 7:9] @ m[:2, :2].T, atol=1e-12)
    assert np.all(np.abs(out["boxes"][:, 6]) <= np.pi)
    np.testing.assert_array_equal(out["box_labels"], s["box_labels"])


def test_rot_scale_flip_known_values():
    s = {"points": np.array([[1.0, 0.0, 2.0, 7.0]]),
         "boxes": np.array([[1.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0, 2.0, 0.0]])}
    aug = GlobalRotScaleFlip()
    out = aug.apply(s, np.pi / 2, 2.0, False, False)
    np.testing.assert_allclose(out["points"], [[0.0, 2.0, 4.0, 7.0]], atol=1e-12)
    np.testing.assert_allclose(out["boxes"], [[0.0, 2.0, 0.0, 8.0, 4.0, 3.0, np.pi / 2, 0.0, 4.0]], atol=1e-12)
    s["boxes"][0, 6] = 0.3
    out = aug.apply(s, 0.0, 1.0, False, True)  # y -> -y: yaw -> -yaw
    assert out["boxes"][0, 6] == pytest.approx(-0.3)
    out = aug.apply(s, 0.0, 1.0, True, False)  # x -> -x: yaw -> pi - yaw, vx -> -vx
    assert out["boxes"][0, 6] == pytest.approx(np.pi - 0.3) and out["boxes"][0, 7] == pytest.approx(-2.0)


def test_rot_scale_flip_is_seeded_and_in_range():
    s = rig_sample()
    aug = GlobalRotScaleFlip()
    a = aug(s, np.random.default_rng(7))
    b = aug(s, np.random.default_rng(7))
    c = aug(s, np.random.default_rng(8))
    np.testing.assert_array_equal(a["points"], b["points"])
    assert not np.array_equal(a["points"], c["points"])
    draws = np.array([aug.draw(np.random.default_rng(i)) for i in range(400)], dtype=np.float64)
    assert draws[:, 0].min() >= -0.3925 and draws[:, 0].max() <= 0.3925
    assert draws[:, 1].min() >= 0.95 and draws[:, 1].max() <= 1.05
    assert 0.35 < draws[:, 2].mean() < 0.65 and 0.35 < draws[:, 3].mean() < 0.65
    with pytest.raises(ValueError, match="rng: expected a numpy.random.Generator"):
        aug(s)
    with pytest.raises(ValueError, match="scale_range"):
        GlobalRotScaleFlip(scale_range=(0.0, 1.0))


def test_resize_halves_focal_and_keeps_projection():
    s = rig_sample()
    out = ImageResize((H // 2, W // 2))(s)
    assert out["images"].shape == (6, 3, H // 2, W // 2) and out["images"].dtype == np.uint8
    assert out["depth_maps"].shape == (6, H // 2, W // 2)
    k0, k1 = s["intrinsics"], out["intrinsics"]
    np.testing.assert_allclose(k1[:, 0, 0], k0[:, 0, 0] / 2)
    np.testing.assert_allclose(k1[:, 1, 1], k0[:, 1, 1] / 2)
    np.testing.assert_allclose(k1[:, :2, 2], k0[:, :2, 2] / 2)
    uv0, z0 = project(s["lidar2img"], s["points"][:, :3])
    uv1, z1 = project(out["lidar2img"], s["points"][:, :3])
    np.testing.assert_allclose(uv1, uv0 / 2, atol=1e-9)
    np.testing.assert_allclose(z1, z0, atol=1e-9)
    np.testing.assert_array_equal(out["cam2lidar"], s["cam2lidar"])
    # a constant image stays constant; a 2x2 block average for exact halving
    img = np.arange(6 * 3 * 4 * 4, dtype=np.float32).reshape(6, 3, 4, 4)
    small = ImageResize((2, 2))({"images": img})["images"]
    np.testing.assert_allclose(small, img.reshape(6, 3, 2, 2, 2, 2).mean(axis=(3, 5)), atol=1e-4)


def test_crop_shifts_principal_point():
    s = rig_sample()
    top, left, h, w = 4, 10, 20, 30
    out = ImageCrop(top, left, h, w)(s)
    np.testing.assert_array_equal(out["images"], s["images"][:, :, top:top + h, left:left + w])
    np.testing.assert_array_equal(out["depth_maps"], s["depth_maps"][:, top:top + h, left:left + w])
    np.testing.assert_allclose(out["intrinsics"][:, 0, 2], s["intrinsics"][:, 0, 2] - left)
    np.testing.assert_allclose(out["intrinsics"][:, 1, 2], s["intrinsics"][:, 1, 2] - top)
    np.testing.assert_allclose(out["intrinsics"][:, 0, 0], s["intrinsics"][:, 0, 0])
    uv0, _ = project(s["lidar2img"], s["points"][:, :3])
    uv1, _ = project(out["lidar2img"], s["points"][:, :3])
    np.testing.assert_allclose(uv1, uv0 - np.array([left, top]), atol=1e-9)
    with pytest.raises(ValueError, match="exceeds the image size 32x56"):
        ImageCrop(20, 0, 20, 10)(s)


def test_point_range_filter_half_open_and_labels_follow():
    pts = np.array([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [-1.0, -1.0, -1.0, 3.0], [0.5, 0.99, 0.5, 4.0],
                    [0.0, 0.0, 1.0, 5.0], [0.2, -1.01, 0.3, 6.0]])
    s = {"points": pts, "point_labels": np.array([1, 2, 3, 4, 5, 6]), "point_instances": np.array([0, 7, 8, 0, 9, 3]),
         "boxes": np.zeros((1, 9)), "num_lidar_pts": np.array([4])}
    out = PointRangeFilter([-1, -1, -1, 1, 1, 1])(s)
    np.testing.assert_array_equal(out["points"][:, 3], [1.0, 3.0, 4.0])
    np.testing.assert_array_equal(out["point_labels"], [1, 3, 4])
    np.testing.assert_array_equal(out["point_instances"], [0, 8, 0])
    assert out["boxes"] is s["boxes"] and out["num_lidar_pts"] is s["num_lidar_pts"]
    assert len(s["points"]) == 6  # the input is untouched
    with pytest.raises(ValueError, match="pc_range"):
        PointRangeFilter([0, 0, 0, 0, 1, 1])


def calibration_only(sample: dict) -> dict:
    out = {k: v for k, v in sample.items() if k not in ("images", "depth_maps")}
    out["image_size"] = tuple(sample["images"].shape[-2:])
    return out


def test_resize_and_crop_without_images_move_the_calibration_the_same_way():
    s = rig_sample()
    for t, hw in ((ImageResize((H // 2, W // 2)), (H // 2, W // 2)), (ImageCrop(4, 10, 20, 30), (20, 30)),
                  (Compose([ImageResize((48, 84)), ImageCrop(2, 3, 40, 70)]), (40, 70))):
        full, calib = t(s), t(calibration_only(s))
        assert "images" not in calib and "depth_maps" not in calib
        assert full["image_size"] == calib["image_size"] == hw == full["images"].shape[-2:]
        for k in ("intrinsics", "lidar2img", "cam2lidar"):
            np.testing.assert_array_equal(calib[k], full[k])
    assert ImageResize((H, W))(calibration_only(s))["image_size"] == (H, W)
    with pytest.raises(ValueError, match="exceeds the image size 32x56"):
        ImageCrop(20, 0, 20, 10)(calibration_only(s))
    with pytest.raises(ValueError, match=r"'image_size'=\[16, 16\] differs from the images' \[32, 56\]"):
        ImageResize((8, 8))(dict(s, image_size=(16, 16)))
    lidar_only = {"points": s["points"]}  # no camera: nothing to do
    assert ImageResize((8, 8))(lidar_only) == lidar_only and ImageCrop(0, 0, 4, 4)(lidar_only) == lidar_only


def test_compose_order_and_errors():
    s = rig_sample()
    t = Compose([ImageResize((16, 28)), ImageCrop(0, 2, 16, 24), GlobalRotScaleFlip()])
    a = t(s, np.random.default_rng(3))
    b = GlobalRotScaleFlip()(ImageCrop(0, 2, 16, 24)(ImageResize((16, 28))(s)), np.random.default_rng(3))
    for k in ("images", "lidar2img", "cam2lidar", "points", "boxes"):
        np.testing.assert_array_equal(a[k], b[k])
    uv0, _ = project(s["lidar2img"], s["points"][:, :3])
    uv1, _ = project(a["lidar2img"], a["points"][:, :3])
    np.testing.assert_allclose(uv1, uv0 / 2 - np.array([2.0, 0.0]), atol=1e-9)
    assert len(Compose([])) == 0 and Compose([])(s) == s
    with pytest.raises(ValueError, match=r"transforms\[1\]: expected a callable"):
        Compose([ImageResize((8, 8)), 3])
    with pytest.raises(ValueError, match=r"transforms\[2\]: expected a callable"):
        Compose([None, ImageResize((8, 8)), 3])
    assert len(Compose([None, ImageResize((8, 8)), None])) == 1  # null entries (a switched-off option) are dropped


# ----- photometric distortion (mmdet3d's PhotoMetricDistortionMultiViewImage) -----------------------------------
def solid(rgb, n: int = 1, hw: tuple[int, int] = (2, 3)) -> np.ndarray:
    """[n, 3, H, W] float32 images of one colour (values in [0, 1])."""
    return np.broadcast_to(np.asarray(rgb, np.float32)[None, :, None, None], (n, 3, *hw)).copy()


def distort(images: np.ndarray, **draw) -> np.ndarray:
    return PhotoMetricDistortion().apply(images, [ViewDistortion(**draw)] * len(images))


def test_photometric_brightness_and_contrast_known_values_clipped():
    im = solid([0.2, 0.5, 0.95])
    np.testing.assert_allclose(distort(im, brightness=25.5)[0, :, 0, 0], [0.3, 0.6, 1.0], atol=1e-6)  # +0.1, clipped
    np.testing.assert_allclose(distort(im, brightness=-102.0)[0, :, 0, 0], [0.0, 0.1, 0.55], atol=1e-6)
    np.testing.assert_allclose(distort(im, contrast=1.5)[0, :, 0, 0], [0.3, 0.75, 1.0], atol=1e-6)
    np.testing.assert_allclose(distort(im, contrast=0.5, contrast_first=True)[0, :, 0, 0], [0.1, 0.25, 0.475],
                               atol=1e-6)
    # the contrast step runs before or after the colour steps: clipping makes the order visible
    first = distort(im, brightness=51.0, contrast=1.5, contrast_first=True)
    np.testing.assert_allclose(first[0, :, 0, 0], [0.6, 1.0, 1.0], atol=1e-6)  # (x + 0.2) * 1.5, clipped
    np.testing.assert_array_equal(distort(im), im)  # nothing drawn: unchanged


def test_photometric_hue_saturation_and_channel_swap_known_values():
    red = solid([1.0, 0.0, 0.0])
    np.testing.assert_allclose(distort(red, hue=120.0)[0, :, 0, 0], [0, 1, 0], atol=1e-6)   # red -> green
    np.testing.assert_allclose(distort(red, hue=-120.0)[0, :, 0, 0], [0, 0, 1], atol=1e-6)  # wraps: 240 = blue
    np.testing.assert_allclose(distort(red, saturation=0.0)[0, :, 0, 0], [1, 1, 1], atol=1e-6)  # grey of V = 1
    half = distort(solid([0.8, 0.4, 0.4]), saturation=2.0)  # S 0.5 -> 1 (clipped at 1 beyond)
    np.testing.assert_allclose(half[0, :, 0, 0], [0.8, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(distort(solid([0.8, 0.4, 0.4]), saturation=5.0), half, atol=1e-6)
    grey = solid([0.4, 0.4, 0.4])  # no hue, no saturation: the colour steps leave it unchanged
    np.testing.assert_allclose(distort(grey, hue=17.0, saturation=1.4), grey, atol=1e-6)
    np.testing.assert_array_equal(distort(solid([0.1, 0.2, 0.3]), permutation=(2, 0, 1))[0, :, 0, 0],
                                  np.float32([0.3, 0.1, 0.2]))


def test_photometric_uint8_images_keep_their_dtype():
    im = (solid([0.2, 0.5, 0.9]) * 255).round().astype(np.uint8)  # 51, 128, 230
    out = distort(im, brightness=40.0)
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out[0, :, 0, 0], [91, 168, 255])


def test_photometric_per_view_seeded_and_geometry_untouched():
    s = rig_sample()
    s["images"] = np.random.default_rng(0).random((6, 3, H, W)).astype(np.float32)
    t = PhotoMetricDistortion()
    a, b = t(s, np.random.default_rng(5)), t(s, np.random.default_rng(5))
    np.testing.assert_array_equal(a["images"], b["images"])  # same rng -> same output
    assert not np.array_equal(t(s, np.random.default_rng(6))["images"], a["images"])
    assert a["images"].dtype == np.float32 and a["images"].min() >= 0 and a["images"].max() <= 1
    # the draws are per view, from the rng in order: view k gets the k-th draw
    rng = np.random.default_rng(5)
    draws = [t.draw_view(rng) for _ in range(6)]
    assert len(set(draws)) == 6
    np.testing.assert_array_equal(a["images"], t.apply(s["images"], draws))
    for key in ("points", "point_labels", "depth_maps", "intrinsics", "cam2lidar", "lidar2img", "boxes", "box_labels"):
        assert a[key] is s[key], key
    np.testing.assert_array_equal(s["images"], np.random.default_rng(0).random((6, 3, H, W)).astype(np.float32))


def test_photometric_draw_follows_mmdet3d():
    t = PhotoMetricDistortion()
    rng = np.random.default_rng(0)
    draws = [t.draw_view(rng) for _ in range(4000)]
    for field in ("brightness", "saturation", "hue", "permutation"):
        assert abs(np.mean([getattr(d, field) is not None for d in draws]) - 0.5) < 0.03, field
    assert abs(np.mean([d.contrast is not None for d in draws]) - 0.5) < 0.03
    assert abs(np.mean([d.contrast_first for d in draws]) - 0.5) < 0.03

    def values(field: str) -> np.ndarray:
        return np.array([getattr(d, field) for d in draws if getattr(d, field) is not None])

    assert np.abs(values("brightness")).max() <= 32 and np.abs(values("hue")).max() <= 18
    assert 0.5 <= values("contrast").min() and values("contrast").max() <= 1.5
    assert 0.5 <= values("saturation").min() and values("saturation").max() <= 1.5
    # the stream: coin, value per step; the mode coin between brightness and the first contrast
    rng, ref = np.random.default_rng(7), np.random.default_rng(7)
    d = t.draw_view(rng)
    want_brightness = ref.uniform(-32, 32) if ref.integers(2) else None
    assert d.brightness == want_brightness and d.contrast_first == bool(ref.integers(2))


def test_photometric_without_images_is_a_no_op():
    s = calibration_only(rig_sample())
    out = PhotoMetricDistortion()(s, np.random.default_rng(0))
    assert out == s and out is not s
    assert PhotoMetricDistortion()({"points": np.zeros((3, 6))}, np.random.default_rng(0))["points"].shape == (3, 6)


@pytest.mark.parametrize("kwargs,match", [
    ({"brightness_delta": -1}, "brightness_delta"), ({"hue_delta": 200}, "hue_delta"),
    ({"contrast_range": [1.5, 0.5]}, "contrast_range"), ({"saturation_range": [-0.1, 1.0]}, "saturation_range"),
    ({"contrast_range": [1.0]}, "contrast_range"),
])
def test_photometric_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PhotoMetricDistortion(**kwargs)


def test_photometric_bad_images_and_rng_are_refused():
    t = PhotoMetricDistortion()
    with pytest.raises(ValueError, match=r"float values in \[0, 255\]; expected \[0, 1\]"):
        t({"images": np.full((1, 3, 2, 2), 255.0, np.float32)}, np.random.default_rng(0))
    with pytest.raises(ValueError, match="expected uint8 or float"):
        t({"images": np.zeros((1, 3, 2, 2), np.int32)}, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"expected \[N, 3, H, W\]"):
        t({"images": np.zeros((3, 2, 2), np.float32)}, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng: expected a numpy.random.Generator"):
        t({"images": np.zeros((1, 3, 2, 2), np.float32)}, None)
