"""unipad.ops.dense_conv.Conv3d: nn.Conv3d's values and gradients, its z-sliced weight gradient where it applies."""
import pytest
import torch
from torch import nn

from unipad.ops.dense_conv import Conv3d, conv3d_weight_grad


def _pair(seed=0, **kw):
    torch.manual_seed(seed)
    ref = nn.Conv3d(**kw).double()
    new = Conv3d(**kw).double()
    new.load_state_dict(ref.state_dict())
    return ref, new


def _run(m, x, gy):
    x = x.clone().requires_grad_()
    y = m(x)
    y.backward(gy)
    grads = [x.grad] + [p.grad for p in m.parameters()]
    m.zero_grad(set_to_none=True)
    return y, grads


@pytest.mark.parametrize(
    "kw",
    [
        {"in_channels": 3, "out_channels": 4, "kernel_size": 3, "padding": 1},
        {"in_channels": 3, "out_channels": 2, "kernel_size": 3, "padding": 1, "bias": False},
        {"in_channels": 2, "out_channels": 3, "kernel_size": (3, 1, 1), "padding": (1, 0, 0)},
        {"in_channels": 2, "out_channels": 3, "kernel_size": (3, 3, 3), "stride": (1, 2, 2), "padding": (0, 1, 1)},
        {"in_channels": 2, "out_channels": 2, "kernel_size": (2, 3, 3), "padding": (1, 2, 2), "dilation": (1, 2, 2)},
        {"in_channels": 2, "out_channels": 3, "kernel_size": 5, "padding": 2},
    ],
)
def test_equals_nn_conv3d_in_float64(kw):
    ref, new = _pair(**kw)
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(2, kw["in_channels"], 4, 7, 6, dtype=torch.float64, generator=gen)
    y_ref = ref(x)
    gy = torch.randn(y_ref.shape, dtype=torch.float64, generator=gen)
    y_ref, g_ref = _run(ref, x, gy)
    y_new, g_new = _run(new, x, gy)
    assert y_new.grad_fn.__class__.__name__.startswith("_Conv3dFn")  # the sliced path ran
    torch.testing.assert_close(y_new, y_ref, rtol=0, atol=0)  # the forward is F.conv3d itself
    assert len(g_new) == len(g_ref)
    for a, b in zip(g_new, g_ref):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_weight_grad_known_answer():
    # 1 x 1 channels, kernel (3, 1, 1) along z, padding 1: dW[j] = sum_z x[z + j - 1] * g[z]
    x = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64).view(1, 1, 3, 1, 1)
    g = torch.tensor([10.0, 20.0, 30.0], dtype=torch.float64).view(1, 1, 3, 1, 1)
    w = torch.zeros(1, 1, 3, 1, 1, dtype=torch.float64)
    dw = conv3d_weight_grad(x, g, w, (1, 1, 1), (1, 0, 0), (1, 1, 1)).flatten()
    assert dw.tolist() == [1 * 20 + 2 * 30, 1 * 10 + 2 * 20 + 3 * 30, 2 * 10 + 3 * 20]


@pytest.mark.parametrize(
    "kw",
    [
        # depth 1: a 2D conv already
        {"in_channels": 2, "out_channels": 2, "kernel_size": (1, 3, 3), "padding": (0, 1, 1)},
        {"in_channels": 2, "out_channels": 2, "kernel_size": 3, "stride": 2, "padding": 1},  # strided along z
        {"in_channels": 2, "out_channels": 2, "kernel_size": 3, "padding": 1, "groups": 2},
        {"in_channels": 2, "out_channels": 2, "kernel_size": 3, "padding": 1, "padding_mode": "circular"},
    ],
)
def test_other_configurations_take_torch_path(kw):
    ref, new = _pair(**kw)
    x = torch.randn(1, 2, 4, 5, 5, dtype=torch.float64)
    y = new(x.requires_grad_())
    assert not y.grad_fn.__class__.__name__.startswith("_Conv3dFn")
    torch.testing.assert_close(y, ref(x), rtol=0, atol=0)


def test_no_grad_and_frozen_weight_take_torch_path():
    _, new = _pair(in_channels=2, out_channels=2, kernel_size=3, padding=1)
    x = torch.randn(1, 2, 3, 4, 4, dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        assert new(x).grad_fn is None
    new.weight.requires_grad_(False)
    assert not new(x).grad_fn.__class__.__name__.startswith("_Conv3dFn")


def test_state_dict_is_nn_conv3d_s():
    ref, new = _pair(in_channels=2, out_channels=3, kernel_size=3, padding=1)
    assert list(new.state_dict()) == list(ref.state_dict()) and isinstance(new, nn.Conv3d)


def test_under_bf16_autocast_like_nn_conv3d():
    ref, new = _pair(in_channels=3, out_channels=4, kernel_size=3, padding=1)
    ref, new = ref.float(), new.float()
    x = torch.randn(1, 3, 4, 6, 6)
    outs = []
    for m in (ref, new):
        xi = x.clone().requires_grad_()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = m(xi)
        assert y.dtype == torch.bfloat16
        y.float().square().sum().backward()
        outs.append((y.float(), xi.grad, m.weight.grad, m.bias.grad))
        assert xi.grad.dtype == m.weight.grad.dtype == torch.float32
    for a, b in zip(*outs):  # bf16 rounds differently per algorithm: compare whole tensors
        assert float((a - b).norm() / b.norm()) < 1e-2
