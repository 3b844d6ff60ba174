"""Chamfer distance: hand-computed values, symmetry, padding masks, empty sets, gradients."""
import math

import pytest
import torch

from unipad.losses.chamfer import chamfer_distance


def test_known_answer_squared_and_plain():
    x = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]])
    y = torch.tensor([[[0.0, 0, 1]]])
    # x -> y: 1 and 2 (squared), mean 1.5; y -> x: nearest is the origin, 1
    d, ok = chamfer_distance(x, y)
    assert d.tolist() == [pytest.approx(2.5)] and ok.tolist() == [True]
    d, _ = chamfer_distance(x, y, squared=False)
    assert d.item() == pytest.approx((1 + math.sqrt(2)) / 2 + 1)


def test_symmetric_and_padding_ignored():
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(3, 5, 3, generator=g), torch.randn(3, 7, 3, generator=g)
    xm = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1], [1, 0, 0, 0, 0]], dtype=torch.bool)
    ym = torch.tensor([[1] * 7, [1, 1, 0, 0, 0, 0, 0], [1, 1, 1, 0, 0, 0, 0]], dtype=torch.bool)
    a, _ = chamfer_distance(x, y, xm, ym)
    b, _ = chamfer_distance(y, x, ym, xm)
    assert torch.allclose(a, b)
    for n in range(3):  # each padded set equals its unpadded computation
        alone, _ = chamfer_distance(x[n : n + 1, xm[n]], y[n : n + 1, ym[n]])
        assert a[n].item() == pytest.approx(alone.item())
    x2 = x.clone()
    x2[~xm] = 1e6  # moving padding changes nothing
    assert torch.allclose(chamfer_distance(x2, y, xm, ym)[0], a)


def test_empty_set_is_undefined_and_zero():
    x, y = torch.zeros(2, 2, 3), torch.ones(2, 3, 3)
    d, ok = chamfer_distance(x, y, None, torch.tensor([[True, False, False], [False, False, False]]))
    assert ok.tolist() == [True, False] and d[1].item() == 0.0 and d[0].item() == pytest.approx(6.0)


def test_finite_gradient_at_coincident_points():
    x = torch.zeros(1, 2, 3, requires_grad=True)
    d, _ = chamfer_distance(x, torch.zeros(1, 1, 3), squared=False)
    d.sum().backward()
    assert torch.isfinite(x.grad).all()


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="expected x"):
        chamfer_distance(torch.zeros(2, 3, 3), torch.zeros(3, 3, 3))
