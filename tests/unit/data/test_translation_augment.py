"""GlobalRotScaleFlip's translation (official UnifiedRotScaleTransFlip order: rotate, scale, shift, flip)."""
from __future__ import annotations

import numpy as np
import pytest

from tests.unit.data.test_transforms import project, rig_sample
from unipad.data.transforms import GlobalRotScaleFlip, points_in_boxes


def test_shift_before_the_flips_known_values():
    s = {"points": np.array([[1.0, 0.0, 2.0, 7.0]]),
         "boxes": np.array([[1.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3, 2.0, 1.0]])}
    aug = GlobalRotScaleFlip()
    out = aug.apply(s, 0.0, 1.0, False, False, (1.0, 2.0, 3.0))
    np.testing.assert_allclose(out["points"], [[2.0, 2.0, 5.0, 7.0]], atol=1e-12)
    np.testing.assert_allclose(out["boxes"], [[2.0, 2.0, 3.0, 4.0, 2.0, 1.5, 0.3, 2.0, 1.0]], atol=1e-12)
    # x mirrored after the shift: x' = -(x + tx); the velocity does not shift
    out = aug.apply(s, np.pi / 2, 2.0, True, False, (1.0, 2.0, 3.0))
    np.testing.assert_allclose(out["points"], [[-1.0, 4.0, 7.0, 7.0]], atol=1e-12)  # R: (0, 1, 2); x2; + t; flip x
    np.testing.assert_allclose(out["boxes"][0, :3], [-1.0, 4.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(out["boxes"][0, 7:9], [2.0, 4.0], atol=1e-12)  # R (2, 1) -> (-1, 2), x2, flip x
    np.testing.assert_allclose(out["aug_matrix"][:3, 3], [-1.0, 2.0, 3.0], atol=1e-12)


def test_shift_keeps_projections_and_boxes_with_their_points():
    s = rig_sample()
    t = (0.7, -0.4, 0.3)
    out = GlobalRotScaleFlip().apply(s, 0.2, 1.05, True, True, t)
    uv0, z0 = project(s["lidar2img"], s["points"][:, :3])
    uv1, z1 = project(out["lidar2img"], out["points"][:, :3])
    np.testing.assert_allclose(uv1, uv0, atol=1e-9)
    np.testing.assert_allclose(z1, z0 * 1.05, atol=1e-9)
    k4 = np.tile(np.eye(4), (6, 1, 1))
    k4[:, :3, :3] = out["intrinsics"]
    np.testing.assert_allclose(out["lidar2img"], k4 @ np.linalg.inv(out["cam2lidar"]), atol=1e-9)
    np.testing.assert_array_equal(points_in_boxes(out["points"], out["boxes"]), points_in_boxes(s["points"], s["boxes"]))
    back = np.c_[out["points"][:, :3], np.ones(len(s["points"]))] @ np.linalg.inv(out["aug_matrix"]).T
    np.testing.assert_allclose(back[:, :3], s["points"][:, :3], atol=1e-9)


def test_zero_std_draws_and_maps_bit_identically_to_no_shift():
    s = rig_sample()
    aug = GlobalRotScaleFlip()
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    out = aug(s, a)
    want = aug.apply(s, *aug.draw(b))  # the four draws only, no translation
    for k in ("points", "boxes", "cam2lidar", "lidar2img", "aug_matrix"):
        np.testing.assert_array_equal(out[k], want[k])
    assert a.random() == b.random()  # no extra draw was taken


def test_shift_draws_per_axis_std():
    aug = GlobalRotScaleFlip(translation_std=(0.5, 0.5, 0.5))
    t = np.array([aug.draw_translation(np.random.default_rng(i)) for i in range(2000)])
    assert t.shape == (2000, 3)
    np.testing.assert_allclose(t.std(0), 0.5, rtol=0.08)
    assert np.abs(t.mean(0)).max() < 0.05
    with pytest.raises(ValueError, match=r"translation_std=\[0.5, -1.0, 0.0\]: expected"):
        GlobalRotScaleFlip(translation_std=(0.5, -1.0, 0.0))


def test_points_in_boxes_known_answer():
    boxes = np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 2.0, np.pi / 2, 0, 0]])  # rotated: 2 m along x, 4 m along y
    xyz = np.array([[0.9, 1.9, 0.0], [1.1, 0.0, 0.0], [0.0, 2.1, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.01]])
    np.testing.assert_array_equal(points_in_boxes(xyz, boxes)[:, 0], [True, False, False, True, False])
