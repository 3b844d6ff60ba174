"""Known answers of the render-panel drawing functions (unipad/plotting/render_panels.py) and the callback on a tiny model."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from hydra.utils import instantiate

from unipad.plotting import render_panels as P
from unipad.callbacks.render_maps import RenderMaps
from tests.conftest import torch_threads


def _cv2_turbo(level: int) -> tuple[int, ...]:
    """cv2's own turbo colour of a 0..255 level, as RGB (independent of panels.turbo)."""
    bgr = cv2.applyColorMap(np.array([[level]], np.uint8), cv2.COLORMAP_TURBO)[0, 0]
    return tuple(int(c) for c in bgr[::-1])


def test_turbo_matches_cv2_levels_and_clips():
    vals = np.array([0.0, 20.0, 40.0, 100.0, -3.0, np.nan])
    out = P.turbo(vals, vmax=40.0)
    assert out.shape == (6, 3) and out.dtype == np.uint8
    assert [tuple(c) for c in out] == [_cv2_turbo(0), _cv2_turbo(128), _cv2_turbo(255), _cv2_turbo(255),
                                       _cv2_turbo(0), _cv2_turbo(0)]


def test_upscale_factor_reaches_min_width():
    assert P.upscale_factor(56, 352) == 7 and 56 * 7 >= 352
    assert P.upscale_factor(176, 352) == 2
    assert P.upscale_factor(400, 352) == 1
    with pytest.raises(ValueError, match="width=0"):
        P.upscale_factor(0, 352)


@pytest.mark.parametrize("depth", [0.0, 10.0, 25.5, 51.0])
def test_colour_bar_pixel_at_known_depth_is_its_turbo_colour(depth):
    width, vmax = 511, 51.0  # column x holds x * 0.1 m: every test depth sits on a column
    bar = P.colour_bar(width, vmax, "depth [m]")
    x = P.bar_x(depth, vmax, width)
    assert x == round(depth / vmax * (width - 1))
    level = int(np.rint(depth / vmax * 255))
    assert tuple(bar[0, x]) == _cv2_turbo(level) == tuple(P.turbo(np.array(depth), vmax))
    # and a ground-truth pixel of that depth in a panel has the same colour as the bar there
    row = P.depth_row(np.full((4, 8), depth), np.ones((4, 8), bool), np.full((4, 8), depth), max_depth=vmax)
    assert (row == bar[0, x]).all(-1).sum() >= 4 * 8 * P.upscale_factor(8, 352) ** 2


def test_nice_ticks():
    assert list(P.nice_ticks(40.0)) == [0, 10, 20, 30, 40]
    assert list(P.nice_ticks(9.0)) == [0, 2, 4, 6, 8]
    assert np.allclose(P.nice_ticks(0.7), [0, 0.2, 0.4, 0.6])


def test_depth_row_panel_width_titles_and_no_data_pixel():
    h, w = 32, 56
    gt = np.linspace(2, 30, h * w).reshape(h, w)
    has = np.ones((h, w), bool)
    has[5, 7] = False  # one pixel without ground truth
    row = P.depth_row(gt, has, gt + 1.0, min_width=352)
    k = P.upscale_factor(w, 352)
    assert k * w >= 352
    assert row.dtype == np.uint8 and row.shape[1] >= 3 * k * w + 2 * P.GAP
    # locate the gt panel: first row below the title strip whose first pixel is not background
    top = next(y for y in range(row.shape[0]) if tuple(row[y, 0]) != P.BACKGROUND)
    gt_panel = row[top : top + h * k, : w * k]
    err_panel = row[top : top + h * k, 2 * (w * k + P.GAP) : 3 * w * k + 2 * P.GAP]
    for panel in (gt_panel, err_panel):
        block = panel[5 * k : 6 * k, 7 * k : 8 * k]
        assert (block == P.NO_DATA).all()
        assert not (panel[6 * k : 7 * k, 7 * k : 8 * k] == P.NO_DATA).all()
    # the rendered panel has no "no data": it shows the prediction everywhere
    pred_panel = row[top : top + h * k, w * k + P.GAP : 2 * w * k + P.GAP]
    assert not (pred_panel == P.NO_DATA).all(-1).any()
    # the error panel's colour at a GT pixel is the turbo colour of |pred - gt| on the error scale
    emax = 0.25 * np.percentile(gt[has], 98)
    assert tuple(err_panel[0, 0]) == tuple(P.turbo(np.array(1.0), emax))


def test_outline_of_a_square_is_its_border_only():
    mask = np.zeros((40, 40), bool)
    mask[10:30, 12:32] = True
    ring = P.outline(mask, thickness=2)
    expected = mask.copy()
    expected[12:28, 14:30] = False  # two pixels in from every side of the square
    assert np.array_equal(ring, expected)
    img = np.zeros((40, 40, 3), np.uint8)
    P.draw_outline(img, mask)
    drawn = (img == P.OUTLINE).all(-1)
    assert np.array_equal(drawn, expected)  # nothing inside, nothing outside
    # a region touching the image edge is outlined along that edge too
    edge = np.zeros((10, 10), bool)
    edge[:, :4] = True
    assert P.outline(edge, 1)[:, 0].all() and P.outline(edge, 1)[0, :4].all()


def test_depth_row_outlines_masked_square_on_the_ground_truth_panel_only():
    h, w = 16, 44  # k = 8
    gt = np.full((h, w), 10.0)
    masked = np.zeros((h, w), bool)
    masked[4:8, 10:14] = True
    row = P.depth_row(gt, np.ones((h, w), bool), gt, masked, min_width=352)
    k = P.upscale_factor(w, 352)
    top = next(y for y in range(row.shape[0]) if tuple(row[y, 0]) != P.BACKGROUND)
    up = P.upsample(masked, k)
    lattice = np.zeros(up.shape, bool)
    lattice[P.MASK_DOTS // 2 :: P.MASK_DOTS, P.MASK_DOTS // 2 :: P.MASK_DOTS] = True
    expected = P.outline(up) | (up & lattice)  # the border, plus sparse dots inside only
    assert (expected & ~up).sum() == 0 and (expected & up & ~P.outline(up)).sum() > 0
    for n in range(3):
        x0 = n * (w * k + P.GAP)
        panel = row[top : top + h * k, x0 : x0 + w * k]
        assert np.array_equal((panel == P.OUTLINE).all(-1), expected if n == 0 else np.zeros_like(expected)), n


def test_dense_depth_row_dims_rendered_pixels_without_a_target():
    h, w = 16, 44
    gt = np.full((h, w), 10.0)
    has = np.ones((h, w), bool)
    has[:4] = False  # the sky
    row = P.depth_row(gt, has, gt, min_width=352, max_depth=20.0)
    k = P.upscale_factor(w, 352)
    top = next(y for y in range(row.shape[0]) if tuple(row[y, 0]) != P.BACKGROUND)
    pred = row[top : top + h * k, w * k + P.GAP : 2 * w * k + P.GAP].astype(float)
    full = P.turbo(np.array(10.0), 20.0).astype(float)
    np.testing.assert_allclose(pred[4 * k :], np.broadcast_to(full, pred[4 * k :].shape))
    np.testing.assert_allclose(pred[: 4 * k], np.broadcast_to(P.DIM * full + (1 - P.DIM) * np.array(P.NO_DATA),
                                                              pred[: 4 * k].shape), atol=1.0)
    sparse = P.depth_row(gt, has, gt, sparse=True, min_width=352, max_depth=20.0)  # sparse LiDAR targets: no dimming
    spred = sparse[top : top + h * k, w * k + P.GAP : 2 * w * k + P.GAP].astype(float)
    np.testing.assert_allclose(spred, np.broadcast_to(full, spred.shape))


def test_sparse_points_become_dots_and_nearest_wins():
    valid = np.zeros((10, 10), bool)
    valid[2, 2] = valid[2, 3] = valid[7, 7] = True
    depth = np.zeros((10, 10))
    depth[2, 2], depth[2, 3], depth[7, 7] = 20.0, 5.0, 8.0
    k, dot = 2, 6
    foot = P.gt_footprint(valid, k, sparse=True, depth=depth, dot=dot)
    dense = P.gt_footprint(valid, k, sparse=False)
    lone = 7 * 10 + 7
    assert (dense == lone).sum() == k * k
    assert (foot == lone).sum() > 4 * k * k  # the lone point is a disc much larger than its 2 x 2 block
    ys, xs = np.nonzero(foot == lone)
    assert ys.min() == 7 * k + k / 2 - dot / 2 and ys.max() == 7 * k + k / 2 + dot / 2 - 1  # centred, 6 px wide
    assert xs.min() == 7 * k + k / 2 - dot / 2 and xs.max() == 7 * k + k / 2 + dot / 2 - 1
    # where the two neighbouring dots overlap, the nearer point (5 m) is drawn
    assert foot[2 * k, 3 * k - 1] == 2 * 10 + 3
    assert (foot == 2 * 10 + 3).sum() > (foot == 2 * 10 + 2).sum()
    assert (foot >= 0).sum() < foot.size  # the rest stays "no data"
    # a dot no wider than the block is the block itself
    assert np.array_equal(P.gt_footprint(valid, 6, sparse=True, depth=depth, dot=6), P.gt_footprint(valid, 6, False))
    # in a panel the dot has the point's colour
    gt = np.where(valid, depth, 0.0)
    img = P.paint(P.turbo(gt, 20.0), foot)
    assert tuple(img[7 * k + 1, 7 * k - 1]) == tuple(P.turbo(np.array(8.0), 20.0))
    assert tuple(img[0, 0]) == P.NO_DATA


def test_sparse_depth_row_draws_error_only_at_points():
    h, w = 12, 44
    valid = np.zeros((h, w), bool)
    valid[6, 20] = True
    gt = np.where(valid, 12.0, 0.0)
    row = P.depth_row(gt, valid, np.full((h, w), 10.0), sparse=True, min_width=352, max_depth=20.0, dot=12)
    k = P.upscale_factor(w, 352)
    assert k == 8
    top = next(y for y in range(row.shape[0]) if tuple(row[y, 0]) != P.BACKGROUND)
    err = row[top : top + h * k, 2 * (w * k + P.GAP) : 3 * w * k + 2 * P.GAP]
    coloured = ~(err == P.NO_DATA).all(-1)
    assert coloured.sum() > k * k and coloured[6 * k + k // 2, 20 * k + k // 2]
    assert tuple(err[6 * k + k // 2, 20 * k + k // 2]) == tuple(P.turbo(np.array(2.0), 5.0))


def test_rgb_row_hatches_masked_patches_and_keeps_visible_pixels():
    h, w = 16, 44
    image = np.full((h, w, 3), 0.5)
    visible = np.ones((h, w), bool)
    visible[:8, :8] = False
    row = P.rgb_row(image, image, visible, min_width=352)
    k = P.upscale_factor(w, 352)
    top = next(y for y in range(row.shape[0]) if tuple(row[y, 0]) != P.BACKGROUND)
    seen = row[top : top + h * k, : w * k]
    target = row[top : top + h * k, 2 * (w * k + P.GAP) : 3 * w * k + 2 * P.GAP]
    hatched = (seen == P.HATCH[0]).all(-1) | (seen == P.HATCH[1]).all(-1)
    assert hatched[: 8 * k, : 8 * k].all() and not hatched[8 * k :].any() and not hatched[:, 8 * k :].any()
    assert (seen[8 * k :] == 128).all() and (target == 128).all()
    assert seen.shape[1] >= 352


def test_depth_row_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="share shape"):
        P.depth_row(np.zeros((4, 4)), np.ones((4, 5), bool), np.zeros((4, 4)))


def test_smooth_fill_interpolates_within_radius():
    values = np.zeros((9, 15))
    valid = np.zeros((9, 15), bool)
    values[4, 4], values[4, 10] = 4.0, 8.0
    valid[4, 4] = valid[4, 10] = True
    filled, ok = P.smooth_fill(values, valid, radius=3.0)
    assert filled[4, 4] == 4.0 and filled[4, 10] == 8.0  # points keep their own depth
    assert ok[4, 7] and filled[4, 7] == pytest.approx(6.0)  # halfway between the two: their mean
    assert ok[2, 4] and filled[2, 4] == pytest.approx(4.0, abs=0.01)  # near one point only: (almost) its depth
    assert not ok[4, 14] and filled[4, 14] == 0.0  # 4 px from the nearest point: left alone
    assert not ok[0, 0] and not ok[8, 7]
    same, same_ok = P.smooth_fill(values, np.zeros_like(valid), 3.0)
    assert np.array_equal(same, values) and not same_ok.any()


# ----- the callback on the preset=test model (untrained), one validation batch ---------------------------------
def _task_and_batch(test_cfg, *overrides):
    cfg = test_cfg(*overrides)
    dm = instantiate(cfg.data)
    dm.setup("fit")
    return instantiate(cfg.task, run_config=None), next(iter(dm.val_dataloader()))


def _outlined(img: np.ndarray) -> int:
    return int((img == P.OUTLINE).all(-1).sum())


def _no_data(img: np.ndarray) -> int:
    return int((img == P.NO_DATA).all(-1).sum())


@pytest.mark.parametrize("load_images", [False, True])
def test_callback_renders_lidar_panels_sparse_and_dense(test_cfg, load_images):
    with torch_threads(1):
        task, batch = _task_and_batch(test_cfg, f"data.load_images={str(load_images).lower()}")
        assert (batch.images is None) == (batch.depth_maps is None) == (not load_images)
        cb = RenderMaps(panel_width=352)
        panels = cb.render(task, batch, "caption")  # calibration-only data: GT from projected LiDAR points
        if load_images:
            sparse = cb.render(task, dataclasses.replace(batch, depth_maps=None))
    assert task.training  # the train flag is restored
    assert set(panels) == {"depth"}  # LiDAR pre-training renders no colour
    img = panels["depth"]
    assert img.dtype == np.uint8 and img.shape[1] >= 3 * 352 + 2 * P.GAP
    assert _outlined(img) > 0  # point-block mask ratio 0.8: masked regions are outlined
    if load_images:  # the exact depth maps cover far more pixels than the projected points
        assert _no_data(sparse["depth"]) > 2 * _no_data(img)


def test_callback_renders_camera_rgb_row_with_the_encoders_mask(test_cfg):
    with torch_threads(1):
        task, batch = _task_and_batch(test_cfg, "modality=camera", "encoder=convnext_pico")
        panels = RenderMaps().render(task, batch)
    assert set(panels) == {"depth", "rgb"}
    rgb = panels["rgb"]
    assert rgb.shape[1] >= 3 * 352 + 2 * P.GAP
    # the camera mask (ratio 0.3, 32-px patches of the padded 32 x 64 test image) hides one of the two patches
    # (many more hatched pixels than the legend's 13 x 13 swatch)
    assert (rgb == P.HATCH[0]).all(-1).sum() > 1000 and (rgb == P.HATCH[1]).all(-1).sum() > 500


@pytest.mark.parametrize("key, value, expected", [
    ("panel_width", 0, "callbacks.render_maps.panel_width=0: expected a positive integer"),
    ("max_depth", -5.0, "callbacks.render_maps.max_depth=-5.0: expected a positive number of metres or null"),
    ("dot_size", 0, "callbacks.render_maps.dot_size=0: expected a positive integer"),
])
def test_callback_rejects_bad_settings(key, value, expected):
    with pytest.raises(ValueError) as err:
        RenderMaps(**{key: value})
    assert str(err.value) == expected


def test_ground_truth_outside_the_volume_is_marked_and_left_out_of_the_scale():
    h, w = 8, 44
    gt = np.full((h, w), 10.0)
    gt[:, 40:] = 90.0  # far wall beyond the box
    inside = gt < 50
    row = P.depth_row(gt, np.ones((h, w), bool), np.full((h, w), 10.0), None, inside, min_width=352)
    k = P.upscale_factor(w, 352)
    top = next(y for y in range(row.shape[0]) if tuple(row[y, 0]) != P.BACKGROUND)
    panels = [row[top : top + h * k, n * (w * k + P.GAP) : n * (w * k + P.GAP) + w * k] for n in range(3)]
    for n in (0, 2):  # ground truth and error panels
        assert (panels[n][:, 40 * k :] == P.OUTSIDE).all() and not (panels[n][:, : 40 * k] == P.OUTSIDE).all(-1).any()
    assert not (panels[1] == P.OUTSIDE).all(-1).any()  # the rendered panel shows what was rendered
    # the depth scale comes from the ground truth inside the volume: 10 m is the top colour
    assert tuple(panels[0][0, 0]) == tuple(P.turbo(np.array(1.0), 1.0))


def test_rgb_row_outlines_the_mask_on_the_input_panel_only():
    h, w = 16, 44
    image = np.full((h, w, 3), 0.5)
    masked = np.zeros((h, w), bool)
    masked[4:8, 10:14] = True
    row = P.rgb_row(image, image, None, masked, min_width=352)
    k = P.upscale_factor(w, 352)
    top = next(y for y in range(row.shape[0]) if tuple(row[y, 0]) != P.BACKGROUND)
    panels = [row[top : top + h * k, n * (w * k + P.GAP) : n * (w * k + P.GAP) + w * k] for n in range(3)]
    assert [int((p == P.OUTLINE).all(-1).sum() > 0) for p in panels] == [1, 0, 0]
