"""Torch-native sparse convs against dense conv3d / conv_transpose3d (float64)."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from unipad.geometry import VolumeGrid, Voxels, voxelize
from unipad.sparse import tensor as sparse_tensor
from unipad.sparse.backend import get_sparse_backend, resolve_backend
from unipad.sparse.conv import SparseConv3d, SparseInverseConv3d, SparseSequential, SubMConv3d
from unipad.sparse.kernel_map import build_conv_map, build_subm_map
from unipad.sparse.tensor import SparseTensor
from unipad.sparse.torch_backend import TorchSparseBackend


def random_sparse(shape=(5, 6, 7), batch=2, channels=3, density=0.3, seed=0, shuffle=False) -> SparseTensor:
    g = torch.Generator().manual_seed(seed)
    occ = torch.rand(batch, *shape, generator=g) < density
    coords = occ.nonzero()  # (b, z, y, x), sorted
    if shuffle:
        coords = coords[torch.randperm(len(coords), generator=g)]
    feats = torch.randn(len(coords), channels, generator=g, dtype=torch.float64, requires_grad=True)
    return SparseTensor(feats, coords, shape, batch)


def at_sites(dense: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """[B, C, Z, Y, X] sampled at coords [V, 4] -> [V, C]."""
    b, z, y, x = coords.unbind(1)
    return dense.permute(0, 2, 3, 4, 1)[b, z, y, x]


def reached_sites(x: SparseTensor, kernel, stride, padding, dilation=(1, 1, 1)) -> torch.Tensor:
    """Dense output positions that at least one active input reaches: [U, 4] sorted."""
    occ = torch.zeros(x.batch_size, 1, *x.spatial_shape, dtype=torch.float64)
    b, z, y, x_ = x.coords.unbind(1)
    occ[b, 0, z, y, x_] = 1.0
    ones = torch.ones(1, 1, *kernel, dtype=torch.float64)
    hits = F.conv3d(occ, ones, stride=stride, padding=padding, dilation=dilation)
    return (hits[:, 0] > 0).nonzero()


def check_grads(loss_sparse, loss_dense, tensors):
    g_s = torch.autograd.grad(loss_sparse, tensors)
    g_d = torch.autograd.grad(loss_dense, tensors)
    for a, b in zip(g_s, g_d):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize(
    "kernel,dilation,shuffle",
    [((3, 3, 3), (1, 1, 1), False), ((3, 1, 5), (1, 1, 1), True), ((3, 3, 3), (2, 1, 1), False), ((1, 1, 1), 1, False)],
)
def test_subm_matches_dense_conv3d(kernel, dilation, shuffle):
    x = random_sparse(shuffle=shuffle)
    conv = SubMConv3d(3, 4, kernel, dilation=dilation, bias=True).double()
    y = conv(x)
    assert y.coords is x.coords and y.features.shape == (x.num_sites, 4)
    dil = (dilation,) * 3 if isinstance(dilation, int) else dilation
    pad = tuple(d * (k // 2) for k, d in zip(kernel, dil))
    dense = F.conv3d(x.to_dense(), conv.weight.permute(0, 4, 1, 2, 3), conv.bias, padding=pad, dilation=dil)
    ref = at_sites(dense, x.coords)
    torch.testing.assert_close(y.features, ref, rtol=1e-10, atol=1e-10)
    w = torch.randn_like(ref)
    check_grads((y.features * w).sum(), (ref * w).sum(), [x.features, conv.weight, conv.bias])


@pytest.mark.parametrize(
    "kernel,stride,padding,dilation",
    [
        ((3, 3, 3), (2, 2, 2), (1, 1, 1), (1, 1, 1)),
        ((3, 3, 1), (2, 2, 1), (1, 1, 0), (1, 1, 1)),  # keep the x axis
        ((2, 2, 2), (2, 2, 2), (0, 0, 0), (1, 1, 1)),  # kernel = stride (neck)
        ((3, 2, 3), (1, 3, 2), (0, 1, 2), (1, 1, 1)),  # regular conv, mixed
        ((3, 3, 3), (2, 2, 2), (2, 2, 2), (2, 2, 2)),  # dilated
    ],
)
def test_strided_conv_matches_dense_conv3d(kernel, stride, padding, dilation):
    x = random_sparse(shape=(6, 7, 9), density=0.15, seed=1)
    conv = SparseConv3d(3, 5, kernel, stride, padding, dilation=dilation, bias=True).double()
    y = conv(x)
    dense = F.conv3d(x.to_dense(), conv.weight.permute(0, 4, 1, 2, 3), conv.bias, stride, padding, dilation)
    assert y.spatial_shape == tuple(dense.shape[-3:])
    torch.testing.assert_close(y.coords, reached_sites(x, kernel, stride, padding, dilation))
    ref = at_sites(dense, y.coords)
    torch.testing.assert_close(y.features, ref, rtol=1e-10, atol=1e-10)
    w = torch.randn_like(ref)
    check_grads((y.features * w).sum(), (ref * w).sum(), [x.features, conv.weight, conv.bias])


@pytest.mark.parametrize(
    "kernel,stride,padding", [((3, 3, 3), (2, 2, 2), (1, 1, 1)), ((3, 3, 1), (2, 1, 1), (1, 1, 0)), ((2, 2, 2), 2, 0)]
)
def test_inverse_conv_matches_conv_transpose3d(kernel, stride, padding):
    x = random_sparse(shape=(6, 8, 7), density=0.2, seed=2)
    down = SparseConv3d(3, 4, kernel, stride, padding, bias=False, indice_key="down1").double()
    up = SparseInverseConv3d(4, 2, kernel, indice_key="down1", bias=True).double()
    mid = down(x)
    mid_feats = torch.randn_like(mid.features, requires_grad=True)  # an independent leaf to check its grad too
    y = up(mid.replace_features(mid_feats))
    assert y.coords is x.coords and y.spatial_shape == x.spatial_shape
    s, p = down.stride, down.padding
    out_size = [(o - 1) * si - 2 * pi + k for o, si, pi, k in zip(mid.spatial_shape, s, p, down.kernel_size)]
    out_pad = [a - b for a, b in zip(x.spatial_shape, out_size)]
    dense = F.conv_transpose3d(
        mid.replace_features(mid_feats).to_dense(), up.weight.permute(4, 0, 1, 2, 3), up.bias, s, p, out_pad
    )
    assert tuple(dense.shape[-3:]) == x.spatial_shape
    ref = at_sites(dense, x.coords)
    torch.testing.assert_close(y.features, ref, rtol=1e-10, atol=1e-10)
    w = torch.randn_like(ref)
    check_grads((y.features * w).sum(), (ref * w).sum(), [mid_feats, up.weight, up.bias])


def test_chain_subm_strided_inverse_gradients_match_dense():
    """SubM -> stride 2 -> inverse, end to end, including gradients through every layer."""
    x = random_sparse(shape=(6, 6, 6), density=0.25, seed=3)
    subm = SubMConv3d(3, 4, 3, bias=False, indice_key="s1").double()
    down = SparseConv3d(4, 5, 3, 2, 1, bias=False, indice_key="d1").double()
    up = SparseInverseConv3d(5, 3, 3, indice_key="d1", bias=False).double()
    y = up(down(subm(x)))
    d = F.conv3d(x.to_dense(), subm.weight.permute(0, 4, 1, 2, 3), padding=1)
    d = d * (x.to_dense().abs().sum(1, keepdim=True) > 0)  # submanifold: only input sites stay active
    d = F.conv3d(d, down.weight.permute(0, 4, 1, 2, 3), stride=2, padding=1)
    mid_sites = reached_sites(x, (3, 3, 3), 2, 1)
    keep = torch.zeros_like(d[:, :1])
    keep[mid_sites[:, 0], 0, mid_sites[:, 1], mid_sites[:, 2], mid_sites[:, 3]] = 1
    d = F.conv_transpose3d(d * keep, up.weight.permute(4, 0, 1, 2, 3), stride=2, padding=1, output_padding=1)
    ref = at_sites(d, x.coords)
    torch.testing.assert_close(y.features, ref, rtol=1e-10, atol=1e-10)
    w = torch.randn_like(ref)
    check_grads((y.features * w).sum(), (ref * w).sum(), [x.features, subm.weight, down.weight, up.weight])


def test_dense_table_and_searchsorted_paths_agree(monkeypatch):
    x = random_sparse(shape=(6, 7, 8), density=0.2, seed=4, shuffle=True)
    maps = {}
    for limit in (1 << 30, 0):
        monkeypatch.setattr(sparse_tensor, "DENSE_TABLE_MAX_CELLS", limit)
        subm = build_subm_map(x.coords, x.spatial_shape, x.batch_size, (3, 3, 3))
        out_coords, _, conv = build_conv_map(x.coords, x.spatial_shape, x.batch_size, (3, 3, 3), (2, 2, 2), (1, 1, 1))
        maps[limit] = (subm, out_coords, conv)
    (a, ca, ka), (b, cb, kb) = maps.values()
    assert a.bounds == b.bounds and torch.equal(a.src, b.src) and torch.equal(a.dst, b.dst)
    assert torch.equal(ca, cb) and torch.equal(ka.dst, kb.dst) and ka.bounds == kb.bounds


def test_indice_key_reuse_and_misuse():
    x = random_sparse()
    a = SubMConv3d(3, 3, 3, indice_key="k").double()
    b = SubMConv3d(3, 3, 3, indice_key="k").double()
    y = a(x)
    kmap = x.cache["k"].kmap
    z = b(y)
    assert x.cache["k"].kmap is kmap and z.cache is x.cache  # reused, one shared cache
    down = SparseConv3d(3, 3, 3, 2, 1, indice_key="k").double()
    with pytest.raises(ValueError, match="indice_key='k'"):
        down(z)
    with pytest.raises(ValueError, match="indice_key='nope'"):
        SparseInverseConv3d(3, 3, 3, indice_key="nope")(z)
    d = SparseConv3d(3, 3, 3, 2, 1, indice_key="d").double()(z)
    with pytest.raises(ValueError, match="kernel_size"):
        SparseInverseConv3d(3, 3, 2, indice_key="d")(d)
    with pytest.raises(ValueError, match="odd"):
        SubMConv3d(3, 3, 2)
    with pytest.raises(ValueError, match="channels"):
        SubMConv3d(4, 3, 3)(x)


def test_duplicate_sites_rejected():
    coords = torch.tensor([[0, 1, 1, 1], [0, 1, 1, 1]])
    x = SparseTensor(torch.zeros(2, 1), coords, (3, 3, 3), 1)
    with pytest.raises(ValueError, match="duplicate"):
        SubMConv3d(1, 1, 3)(x)


def test_from_voxels_to_dense_and_sequential():
    grid = VolumeGrid([0, 0, 0, 4, 4, 2], [1, 1, 1])
    pts = torch.tensor([[0.5, 0.5, 0.5, 1.0], [3.5, 2.5, 1.5, 2.0], [0.6, 0.4, 0.2, 3.0]], dtype=torch.float64)
    vox = voxelize(pts, torch.tensor([0, 1, 0]), grid, batch_size=2)
    x = SparseTensor.from_voxels(vox)
    dense = x.to_dense()
    assert dense.shape == (2, 4, 2, 4, 4)
    torch.testing.assert_close(dense[0, 3, 0, 0, 0], torch.tensor(2.0, dtype=torch.float64))
    torch.testing.assert_close(dense[1, :, 1, 2, 3], pts[1])
    assert int((dense.abs().sum(1) > 0).sum()) == 2
    seq = SparseSequential(SubMConv3d(4, 2, 3, bias=False), torch.nn.BatchNorm1d(2), torch.nn.ReLU()).double()
    out = seq(x)
    assert out.features.shape == (2, 2) and (out.features >= 0).all()


def test_empty_input_and_backend_selection():
    x = SparseTensor(torch.zeros(0, 3), torch.zeros(0, 4, dtype=torch.long), (4, 4, 4), 1)
    y = SparseConv3d(3, 2, 3, 2, 1)(SubMConv3d(3, 3, 3)(x))
    assert y.features.shape == (0, 2) and y.to_dense().shape == (1, 2, 2, 2, 2)
    assert resolve_backend("torch") == "torch"
    assert resolve_backend("auto") in ("torch", "spconv")
    assert isinstance(get_sparse_backend("torch"), TorchSparseBackend)
    with pytest.raises(ValueError, match="backend"):
        resolve_backend("cuda")
    if not torch.cuda.is_available():
        assert resolve_backend("auto") == "torch"
        with pytest.raises(ValueError, match="spconv"):
            resolve_backend("spconv")


def test_voxels_dataclass_roundtrip():
    v = Voxels(torch.ones(2, 3), torch.tensor([[0, 0, 0, 0], [0, 1, 2, 3]]), (2, 3, 4), 1)
    x = SparseTensor.from_voxels(v)
    assert x.spatial_shape == (2, 3, 4) and x.num_sites == 2 and x.batch_size == 1


def test_to_dense_gradcheck_multi_frame():
    x = random_sparse(shape=(2, 3, 4), batch=3, channels=2, density=0.5, seed=5)
    assert torch.autograd.gradcheck(lambda f: x.replace_features(f).to_dense(), (x.features,))


def test_sparse_conv_under_bf16_autocast_matches_float32():
    """Under autocast the sparse conv computes in bf16 (like a dense conv) and stays close to float32."""
    import torch

    from unipad.sparse.conv import SubMConv3d
    from unipad.sparse.tensor import SparseTensor

    g = torch.Generator().manual_seed(0)
    coords = torch.unique(torch.randint(0, 6, (40, 3), generator=g), dim=0)
    coords = torch.cat([torch.zeros(len(coords), 1, dtype=torch.long), coords], 1)
    x = SparseTensor(torch.randn(len(coords), 4, generator=g), coords, (6, 6, 6), 1)
    conv = SubMConv3d(4, 8, 3, bias=True)
    ref = conv(x).features
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x).features
    assert out.dtype == torch.bfloat16
    assert torch.allclose(out.float(), ref, atol=0.05, rtol=0.05)
