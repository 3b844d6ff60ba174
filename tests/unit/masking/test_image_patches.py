"""Patch-wise image mask."""
from __future__ import annotations

import math

import pytest
import torch

from unipad.masking.image_patches import ImagePatchMask, mask_to_pixels, upsample_mask


@pytest.mark.parametrize("ratio", [0.3, 0.5, 0.9])
@pytest.mark.parametrize("hw", [(64, 96), (900, 1600), (70, 33)])
def test_shape_and_exact_ratio_per_view(ratio, hw):
    mask = ImagePatchMask(ratio, 32)
    vis = mask(5, hw, torch.Generator().manual_seed(0))
    h, w = math.ceil(hw[0] / 32), math.ceil(hw[1] / 32)
    assert vis.shape == (5, 1, h, w) and vis.dtype == torch.bool
    n_masked = (~vis).flatten(1).sum(1)
    assert n_masked.tolist() == [round(ratio * h * w)] * 5
    assert mask.num_masked(hw) == round(ratio * h * w)


def test_paper_layout_928x1600():
    vis = ImagePatchMask()(6, (928, 1600), torch.Generator().manual_seed(3))
    assert vis.shape == (6, 1, 29, 50)
    assert ((~vis).flatten(1).sum(1) == round(0.3 * 29 * 50)).all()  # 435 of 1450 patches
    assert not torch.equal(vis[0], vis[1])  # views are masked independently


def test_deterministic_with_generator():
    mask = ImagePatchMask(0.3, 16)
    a = mask(4, (64, 64), torch.Generator().manual_seed(7))
    b = mask(4, (64, 64), torch.Generator().manual_seed(7))
    c = mask(4, (64, 64), torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_every_patch_equally_likely():
    vis = ImagePatchMask(0.3, 32)(4000, (64, 128), torch.Generator().manual_seed(0))  # 2 x 4 patches
    freq = (~vis).double().mean(0).flatten()  # round(0.3 * 8) = 2 of 8 masked -> 0.25 each
    assert torch.allclose(freq, torch.full_like(freq, 0.25), atol=0.03)


@pytest.mark.parametrize("ratio", [0.0, 1.0, -0.1, 1.5])
def test_bad_ratio(ratio):
    with pytest.raises(ValueError, match=r"mask.ratio=.*expected a value in \(0, 1\)"):
        ImagePatchMask(ratio)


def test_bad_patch_size():
    with pytest.raises(ValueError, match="mask.patch_size=0"):
        ImagePatchMask(0.3, 0)


def test_upsample_known_answer():
    m = torch.tensor([[[[True, False], [False, True]]]])
    up = upsample_mask(m, (4, 6))
    expected = torch.tensor([[1, 1, 1, 0, 0, 0], [1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 1, 1]], dtype=torch.bool)
    assert torch.equal(up[0, 0], expected)
    with pytest.raises(ValueError, match="not a multiple"):
        upsample_mask(m, (5, 6))
    # explicit factor + crop / edge extension
    cropped = torch.tensor([[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 1, 1]], dtype=torch.bool)
    assert torch.equal(upsample_mask(m, (3, 4), 2)[0, 0], cropped)
    extended = torch.tensor([[1, 1, 0, 0, 0], [1, 1, 0, 0, 0], [0, 0, 1, 1, 1]], dtype=torch.bool)
    assert torch.equal(upsample_mask(m, (3, 5), 2)[0, 0], extended)


def test_pixels_follow_patch_of_each_pixel():
    mask = ImagePatchMask(0.5, 32)
    hw = (70, 100)  # not a multiple of 32: partial last patches
    vis = mask(3, hw, torch.Generator().manual_seed(2))
    pix = mask.pixels(vis, hw)
    assert pix.shape == (3, 1, 70, 100)
    yy, xx = torch.meshgrid(torch.arange(70), torch.arange(100), indexing="ij")
    assert torch.equal(pix[:, 0], vis[:, 0][:, yy // 32, xx // 32])
    assert torch.equal(mask_to_pixels(vis, hw, 32), pix)
    # a stride-4 feature map of that image (floor(70/4) x floor(100/4)) with factor 32 / 4 = 8
    f = upsample_mask(vis, (17, 25), 8)
    fy, fx = torch.meshgrid(torch.arange(17), torch.arange(25), indexing="ij")
    assert torch.equal(f[:, 0], vis[:, 0][:, fy * 4 // 32, fx * 4 // 32])
    # ceil-sized maps one cell larger than the repeated grid reuse the last cell
    g = upsample_mask(vis, (3, 5), 1)
    assert torch.equal(g[:, 0, :, :4], vis[:, 0]) and torch.equal(g[:, 0, :, 4], vis[:, 0, :, 3])
