"""GridMask: the official construction on tiny images, training-only, generator-deterministic."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from unipad.encoders.grid_mask import GridMask, GridMaskDraw, rotate_nearest


def test_known_answer_mask_on_a_tiny_image():
    # H x W = 6 x 8: canvas 9 x 12, central window rows 1..6, cols 2..9; d = 4 -> stripe length 2;
    # st_h = 1, st_w = 2: canvas row stripes [1, 3) [5, 7) (9 // 4 = 2 periods), column stripes [2, 4) [6, 8) [10, 12)
    g = GridMask(prob=1.0)
    keep = g.keep_mask((6, 8), GridMaskDraw(d=4, st_h=1, st_w=2)).numpy()
    canvas_rows = np.zeros(9, bool)
    canvas_rows[[1, 2, 5, 6]] = True
    canvas_cols = np.zeros(12, bool)
    canvas_cols[[2, 3, 6, 7, 10, 11]] = True
    rows, cols = canvas_rows[1:7], canvas_cols[2:10]  # rows 1..6, cols 2..9 of the canvas
    # mode=1: a pixel on any stripe is kept; the squares between the stripes are zeroed
    want = (rows[:, None] | cols[None, :]).astype(np.float32)
    np.testing.assert_array_equal(keep, want)
    assert want.tolist()[0] == [1, 1, 1, 1, 1, 1, 1, 1]  # row 1 of the canvas is a stripe
    assert want.tolist()[2] == [1, 1, 0, 0, 1, 1, 0, 0]  # row 3: off the stripes, the column stripes remain
    # mode 0 keeps the complement
    keep0 = GridMask(mode=0, prob=1.0).keep_mask((6, 8), GridMaskDraw(d=4, st_h=1, st_w=2)).numpy()
    np.testing.assert_array_equal(keep0, 1 - want)


def test_use_h_use_w_select_the_stripe_directions():
    draw = GridMaskDraw(d=4, st_h=0, st_w=0)
    only_w = GridMask(use_h=False, mode=0, prob=1.0).keep_mask((8, 8), draw)  # mode 0: zeroed = stripes
    assert torch.equal(only_w[0], only_w[5])  # columns only: every row alike
    assert not torch.equal(only_w[:, 0], only_w[:, 3])
    none = GridMask(use_h=False, use_w=False, mode=0, prob=1.0).keep_mask((8, 8), draw)
    assert torch.all(none == 1)


def test_zeroed_fraction_is_one_minus_ratio_squared():
    # d = 8 with phases 0: the 40 x 40 window covers 5 whole periods per axis -> zeroed exactly (1 - 0.5)^2
    g = GridMask(prob=1.0)
    keep = g.keep_mask((40, 40), GridMaskDraw(d=8, st_h=0, st_w=0))
    assert float(1 - keep.mean()) == pytest.approx(0.25, abs=1e-12)
    assert g.length(8) == 4 and g.length(7) == 4 and g.length(2) == 1  # int(d * ratio + 0.5), clamped to d - 1
    # over random draws (d in [2, H)): about a quarter zeroed (odd periods zero a little less; a large period can
    # leave the window's edge without a stripe, which zeroes more: 0.257 here, 0.28 at 928 x 1600)
    gen = torch.Generator().manual_seed(0)
    fractions = []
    for _ in range(200):
        draw = g.draw(64, gen)
        fractions.append(float(1 - g.keep_mask((64, 96), draw).mean()))
    assert 0.22 < np.mean(fractions) < 0.30, np.mean(fractions)


def test_forward_zeroes_the_masked_pixels_and_is_deterministic():
    g = GridMask(prob=1.0).train()
    x = torch.randn(2, 3, 16, 24) + 10.0  # no pixel is 0 before masking
    y = g(x, torch.Generator().manual_seed(3))
    draw = GridMask(prob=1.0).draw(16, torch.Generator().manual_seed(3))
    keep = g.keep_mask((16, 24), draw)
    assert torch.equal(y, x * keep)  # one mask for every image and channel
    assert torch.equal(y == 0, (keep == 0).expand_as(y))
    assert torch.equal(g(x, torch.Generator().manual_seed(3)), y)  # same generator state -> same output
    assert not torch.equal(g(x, torch.Generator().manual_seed(4)), y)


def test_eval_mode_is_the_identity():
    g = GridMask(prob=1.0).eval()
    x = torch.randn(2, 3, 16, 24)
    gen = torch.Generator().manual_seed(0)
    state = gen.get_state()
    assert g(x, gen) is x
    assert torch.equal(gen.get_state(), state)  # no draw in eval mode


def test_applied_with_probability_prob():
    g = GridMask(prob=0.7).train()
    x = torch.ones(1, 3, 16, 16)
    gen = torch.Generator().manual_seed(0)
    masked = sum(bool((g(x, gen) == 0).any()) for _ in range(1000))
    assert 650 < masked < 750, masked  # 700 +- 3.5 sigma
    assert torch.equal(GridMask(prob=0.0).train()(x, gen), x)


def test_offset_fills_the_masked_pixels_with_noise():
    g = GridMask(offset=True, prob=1.0).train()
    x = torch.full((1, 3, 16, 16), 5.0)
    y = g(x, torch.Generator().manual_seed(1))
    masked = y != 5.0
    assert masked.any() and bool(((y[masked] >= -1) & (y[masked] < 1)).all())


def test_rotate_one_never_rotates_and_rotation_follows_pil():
    gen = torch.Generator().manual_seed(0)
    assert all(GridMask(rotate=1, prob=1.0).draw(32, gen).angle == 0 for _ in range(20))
    angles = {GridMask(rotate=5, prob=1.0).draw(32, gen).angle for _ in range(100)}
    assert angles == {0, 1, 2, 3, 4}
    rng = np.random.default_rng(0)
    m = (rng.random((36, 60)) > 0.5).astype(np.uint8)
    for angle in (17, 33, 45, 200):
        ref = np.asarray(Image.fromarray(m).rotate(angle))  # PIL: nearest, counter-clockwise, 0 outside
        out = rotate_nearest(torch.from_numpy(m), angle).numpy()
        assert (out != ref).mean() < 0.01, angle  # equal up to pixel-boundary rounding
    sq = (rng.random((20, 20)) > 0.5).astype(np.uint8)
    np.testing.assert_array_equal(rotate_nearest(torch.from_numpy(sq), 90).numpy(), np.rot90(sq))
    np.testing.assert_array_equal(rotate_nearest(torch.from_numpy(sq), 0).numpy(), sq)


@pytest.mark.parametrize("kwargs,match", [
    ({"ratio": 0.0}, "ratio"), ({"ratio": 1.0}, "ratio"), ({"mode": 2}, "mode"), ({"prob": 1.5}, "prob"),
    ({"rotate": 0}, "rotate"), ({"rotate": 1.5}, "rotate"), ({"use_h": "yes"}, "use_h"),
])
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GridMask(**kwargs)


def test_too_small_image_is_refused():
    with pytest.raises(ValueError, match="height 2"):
        GridMask(prob=1.0).train()(torch.zeros(1, 3, 2, 8))


def test_camera_branch_applies_it_in_training_only():
    from unipad.encoders.camera_branch import CameraBranch
    from unipad.geometry import VolumeGrid
    from unipad.types import SensorBatch

    seen = []

    class Backbone(torch.nn.Module):
        def forward(self, images, visible):
            seen.append(images.clone())
            return [images]

    class ViewTransform(torch.nn.Module):
        def forward(self, levels, lidar2img, hw):
            return type("Out", (), {"volume": torch.zeros(1, 1, 1, 1, 1), "depth_logits": None, "depth_bins": None})

    grid = VolumeGrid([-1.0, -1.0, -1.0, 1.0, 1.0, 1.0], [2.0, 2.0, 2.0])
    branch = CameraBranch(grid, Backbone(), torch.nn.Identity(), ViewTransform(), grid_mask=GridMask(prob=1.0))
    images = torch.rand(1, 2, 3, 30, 40)
    batch = SensorBatch(points=torch.zeros(0, 6), points_batch=torch.zeros(0, dtype=torch.long), images=images,
                        lidar2img=torch.eye(4).expand(1, 2, 4, 4))
    branch.train()(batch, torch.Generator().manual_seed(0))
    branch.eval()(batch, torch.Generator().manual_seed(0))
    train_in, eval_in = seen
    assert train_in.shape == eval_in.shape == (2, 3, 32, 64)  # normalised and padded to 32 before the mask
    keep = GridMask(prob=1.0).keep_mask((32, 64), GridMask(prob=1.0).draw(32, torch.Generator().manual_seed(0)))
    assert torch.allclose(train_in, eval_in * keep)
    assert (train_in[..., :30, :40] == 0).any() and not (eval_in[..., :30, :40] == 0).any()


@pytest.mark.parametrize("modality", ["camera", "fusion"])
def test_detection_recipes_turn_on_the_official_augmentations(modality, tmp_path):
    from hydra.utils import instantiate

    from tests.conftest import compose_config
    from unipad.data.transforms import PhotoMetricDistortion

    cfg = compose_config(["task=detection", f"modality={modality}", "preset=test", "encoder=convnext_pico"],
                         run_dir=tmp_path / "det")
    branch = instantiate(cfg.branches.camera)
    g = branch.grid_mask
    assert isinstance(g, GridMask)
    assert (g.use_h, g.use_w, g.rotate, g.offset, g.ratio, g.mode, g.prob) == (True, True, 1, False, 0.5, 1, 0.7)
    photo = instantiate(cfg.augment.photometric)
    assert isinstance(photo, PhotoMetricDistortion)
    assert (photo.brightness_delta, photo.contrast_range, photo.saturation_range, photo.hue_delta) == (
        32.0, (0.5, 1.5), (0.5, 1.5), 18.0)
    paper = compose_config([f"experiment=paper_detection_{modality}"], run_dir=tmp_path / "paper")
    assert paper.branches.camera.grid_mask.prob == 0.7 and paper.augment.photometric.hue_delta == 18
    # the official pre-trainings have neither
    pre = compose_config([f"modality={modality}", "preset=test"], run_dir=tmp_path / "pre")
    assert pre.branches.camera.grid_mask is None and "augment" not in pre
