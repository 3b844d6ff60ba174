"""The camera lift's pooling (unipad.ops.lift): the C splat and voxel rows against their torch references."""
import pytest
import torch

from tests.conftest import torch_threads
from unipad.geometry import VolumeGrid
from unipad.ops import lift

needs_kernels = pytest.mark.skipif(not lift.available(), reason="no C compiler: kernels not built")

GRID = VolumeGrid([-2.0, -2.0, -1.0, 2.0, 2.0, 1.0], [1.0, 1.0, 1.0])  # X = Y = 4, Z = 2


def _inputs(dtype, BN=3, D=5, HW=7, C=19, cells=11, seed=0):
    """prob [BN, D, HW] (softmax over D), ctx [BN, C, HW], index [BN, D, HW] with a third of the points at -1
    and many points per cell (C = 19: two lanes of 8 and a tail in the backward's dot product)."""
    gen = torch.Generator().manual_seed(seed)
    prob = torch.randn(BN, D, HW, generator=gen, dtype=torch.float64).softmax(1).to(dtype)
    ctx = torch.randn(BN, C, HW, generator=gen, dtype=torch.float64).to(dtype)
    index = torch.randint(-cells // 2, cells, (BN, D, HW), generator=gen).clamp_min(-1)
    return prob, ctx, index, cells


def _value_and_grads(fn, prob, ctx, index, cells, gout):
    p, c = prob.clone().requires_grad_(), ctx.clone().requires_grad_()
    out = fn(p, c, index, cells)
    return (out, *torch.autograd.grad(out, (p, c), gout))


@needs_kernels
@pytest.mark.parametrize("threads", [1, 2])
def test_splat_equals_the_outer_product_reference_in_float64(threads):
    prob, ctx, index, cells = _inputs(torch.float64)
    assert (index < 0).any() and index.max() == cells - 1
    gout = torch.randn(cells, ctx.shape[1], generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    with torch_threads(threads):
        fast = _value_and_grads(lift.splat, prob, ctx, index, cells, gout)
    ref = _value_and_grads(lift.splat_reference, prob, ctx, index, cells, gout)
    for name, a, b in zip(("volume", "d prob", "d ctx"), fast, ref):
        assert torch.allclose(a, b, rtol=1e-12, atol=1e-12), name
    # a point outside the grid gets no probability gradient; one inside gets <ctx, gout[cell]>
    bn, d, q = (index < 0).nonzero()[0].tolist()
    assert fast[1][bn, d, q] == 0
    bn, d, q = (index >= 0).nonzero()[0].tolist()
    assert torch.allclose(fast[1][bn, d, q], ctx[bn, :, q] @ gout[index[bn, d, q]])


@needs_kernels
def test_splat_forward_is_bit_identical_to_the_reference_in_float32():
    prob, ctx, index, cells = _inputs(torch.float32, BN=2, D=9, HW=30, C=40, cells=6)
    with torch_threads(2):  # channel blocks of 16 floats: 16 + 16 + 8 over two threads
        fast = lift.splat(prob, ctx, index, cells)
    assert torch.equal(fast, lift.splat_reference(prob, ctx, index, cells))


def test_torch_path_in_chunks_equals_the_reference(monkeypatch):
    """Without the kernels (CUDA, bf16, no compiler): chunks of 4 (camera, bin) rows, cut inside cameras."""
    monkeypatch.setattr(lift, "CHUNK_ELEMENTS", 4 * 7 * 19)
    monkeypatch.setattr(lift, "usable", lambda *t: False)
    prob, ctx, index, cells = _inputs(torch.float64)  # 15 rows of 7 cells: chunks of 4, 4, 4, 3
    gout = torch.randn(cells, ctx.shape[1], generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    fast = _value_and_grads(lift.splat, prob, ctx, index, cells, gout)
    ref = _value_and_grads(lift.splat_reference, prob, ctx, index, cells, gout)
    assert torch.equal(fast[0], ref[0])  # the forward adds the same products in the same order
    for name, a, b in zip(("d prob", "d ctx"), fast[1:], ref[1:]):
        assert torch.allclose(a, b, rtol=1e-12, atol=1e-12), name
    # a point outside the grid reads no volume gradient: its own is 0 even where row 0 (its clamped row) is NaN
    out_only = torch.where(index == 0, -1, index)
    gnan = gout.clone()
    gnan[0] = float("nan")
    _, d_prob, d_ctx = _value_and_grads(lift.splat, prob, ctx, out_only, cells, gnan)
    assert torch.isfinite(d_prob).all() and torch.isfinite(d_ctx).all() and (d_prob[out_only < 0] == 0).all()
    # bf16 (autocast): bf16 sums (index_add rounds once per call, so per chunk), within bf16's precision
    low = lift.splat(prob.bfloat16(), ctx.bfloat16(), index, cells)
    assert low.dtype == torch.bfloat16 and torch.allclose(low.double(), ref[0], rtol=2e-2, atol=2e-2)
    mixed = lift.splat(prob.float(), ctx.bfloat16(), index, cells)
    assert mixed.dtype == torch.float32
    assert torch.equal(mixed, lift.splat_reference(prob.float(), ctx.bfloat16(), index, cells))
    with pytest.raises(ValueError, match="lift.splat"):
        lift.splat(prob, ctx[:, :, :-1], index, cells)


@needs_kernels
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_voxel_index_equals_the_reference_on_faces_outside_and_strided_rows(dtype):
    gen = torch.Generator().manual_seed(2)
    homo = torch.rand(2, 200, 4, generator=gen, dtype=dtype) * 6 - 3  # inside and up to 1 m beyond every face
    homo[0, :8, :3] = torch.tensor([[-2.0, -2.0, -1.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0],
                                    [1.0, 0.0, -1.0], [-2.001, 0.0, 0.0], [1.9999, 1.9999, 0.9999],
                                    [float("nan"), 0.0, 0.0]], dtype=dtype)
    points = homo[..., :3]  # rows 4 apart
    with torch_threads(2):
        index = lift.voxel_index(points, GRID)
    ref = lift.voxel_index_reference(points.contiguous(), GRID)
    assert torch.equal(index, ref)
    # known answers: the low corner is voxel 0; a point on a high face is outside; batch 1 starts at 32 rows
    assert index[0, :8].tolist() == [0, -1, -1, -1, 11, -1, 31, -1]
    assert ((index[1] == -1) | (index[1] >= 32)).all() and (index[1] >= 32).any()


@needs_kernels
def test_bf16_inputs_on_cpu_run_the_kernels_in_float32():
    """bf16 autocast: prob / ctx in bf16 are splatted by the kernels in float32 (a float32 volume, equal to the
    reference on the same values in float32), and their gradients come back in bf16."""
    prob, ctx, index, cells = _inputs(torch.float32, BN=2, D=9, HW=30, C=40, cells=6)
    p16, c16 = prob.bfloat16().requires_grad_(True), ctx.bfloat16().requires_grad_(True)
    out = lift.splat(p16, c16, index, cells)
    assert out.dtype == torch.float32
    assert torch.equal(out, lift.splat_reference(p16.detach().float(), c16.detach().float(), index, cells))
    out.sum().backward()
    assert p16.grad.dtype == torch.bfloat16 and c16.grad.dtype == torch.bfloat16
