"""LiDAR sparse encoder + neck -> dense unified volume."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from unipad.encoders.lidar_voxelnet import LidarVoxelEncoder
from unipad.geometry import Voxels, voxelize

# unified grid 16 x 16 x 4 (X, Y, Z) of 1 x 1 x 1 m; input stride (4, 4, 2) -> input 64 x 64 x 8
KW = dict(
    pc_range=[-8, -8, -2, 8, 8, 2],
    voxel_size=[1.0, 1.0, 1.0],
    input_stride=[4, 4, 2],
    in_channels=4,
    channels=[8, 12, 16],
    out_channels=10,
    blocks_per_stage=1,
    neck_scales=2,
    backend="torch",
)


def make_encoder(seed: int = 0, **over) -> LidarVoxelEncoder:
    torch.manual_seed(seed)
    return LidarVoxelEncoder(**{**KW, **over})


def scan(enc: LidarVoxelEncoder, seed: int = 0, n: int = 1500, lo=(-8.0, -8.0, -2.0), hi=(8.0, 8.0, 2.0), batch=2):
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(lo), torch.tensor(hi)
    xyz = lo + torch.rand(n * batch, 3, generator=g) * (hi - lo)
    pts = torch.cat([xyz, torch.rand(n * batch, 1, generator=g)], 1)
    return voxelize(pts, torch.arange(batch).repeat_interleave(n), enc.input_grid, batch_size=batch)


def test_levels_and_output_shape():
    enc = make_encoder()
    assert enc.input_grid.shape_zyx == (8, 64, 64) and enc.grid.shape_zyx == (4, 16, 16)
    # z needs one halving (stride 2), x/y two: z is kept after level 1
    assert enc.level_factors == [(1, 1, 1), (2, 2, 2), (2, 4, 4)]
    out = enc(scan(enc))
    assert out.shape == (2, 10, 4, 16, 16) and out.dtype == torch.float32 and torch.isfinite(out).all()
    assert (out >= 0).all() and (out > 0).any()


def reached_unified(enc: LidarVoxelEncoder, vox: Voxels) -> torch.Tensor:
    """[B, Z, Y, X] bool: unified cells any neck branch can reach from the input sites."""
    occ = torch.zeros(vox.batch_size, 1, *vox.spatial_shape)
    c = vox.coords
    occ[c[:, 0], 0, c[:, 1], c[:, 2], c[:, 3]] = 1.0
    levels = [occ]
    for f_prev, f in zip(enc.level_factors[:-1], enc.level_factors[1:]):
        s = tuple(b // a for a, b in zip(f_prev, f))
        k = tuple(3 if si > 1 else 1 for si in s)
        p = tuple(1 if si > 1 else 0 for si in s)
        levels.append((F.conv3d(levels[-1], torch.ones(1, 1, *k), stride=s, padding=p) > 0).float())
    reach = torch.zeros(vox.batch_size, *enc.grid.shape_zyx, dtype=torch.bool)
    for level in enc.neck_levels:
        r = tuple(s // f for s, f in zip(enc.input_stride[::-1], enc.level_factors[level]))
        reach |= F.max_pool3d(levels[level], r, r)[:, 0] > 0
    return reach


def test_zero_outside_receptive_field_and_for_empty_frames():
    enc = make_encoder()
    # frame 0: points only in the corner x, y in [-8, -6); frame 1: nothing at all
    vox = scan(enc, n=400, lo=(-8.0, -8.0, -2.0), hi=(-6.0, -6.0, 2.0), batch=1)
    vox = Voxels(vox.features, vox.coords, vox.spatial_shape, batch_size=2)
    out = enc(vox)
    active = out.abs().sum(1) > 0  # [B, Z, Y, X]
    assert active[0, :, :3, :3].any()
    assert not active[0, :, 4:, :].any() and not active[0, :, :, 4:].any()
    assert not active[1].any()
    # exactly: no output outside the cells the sparse convs can reach
    assert not (active & ~reached_unified(enc, vox)).any()
    vox2 = scan(enc, seed=3, n=300)
    out2 = enc(vox2)
    assert not ((out2.abs().sum(1) > 0) & ~reached_unified(enc, vox2)).any()


def test_gradients_flow_to_every_parameter_and_input():
    enc = make_encoder()
    vox = scan(enc, seed=1)
    feats = vox.features.clone().requires_grad_(True)
    out = enc(Voxels(feats, vox.coords, vox.spatial_shape, vox.batch_size))
    (out * torch.linspace(0, 1, out.numel()).view_as(out)).sum().backward()
    assert feats.grad is not None and feats.grad.abs().sum() > 0
    for name, p in enc.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_deterministic_and_checkpoint_round_trip():
    enc = make_encoder(seed=0)
    vox = scan(enc, seed=2)
    enc.train()
    enc(vox)  # update BN running stats so the eval forward uses non-trivial statistics
    enc.eval()
    with torch.no_grad():
        a, b = enc(vox), enc(vox)
    assert torch.equal(a, b)
    with torch.no_grad():
        assert torch.equal(make_encoder(seed=0).train()(vox), make_encoder(seed=0).train()(vox))
    fresh = make_encoder(seed=123)
    result = fresh.load_state_dict(enc.state_dict(), strict=True)
    assert not result.missing_keys and not result.unexpected_keys
    fresh.eval()
    with torch.no_grad():
        assert torch.equal(fresh(vox), a)
    assert all(k.endswith(("weight", "bias", "running_mean", "running_var", "num_batches_tracked"))
               for k in enc.state_dict())


def test_paper_like_levels_and_bad_input():
    enc = LidarVoxelEncoder([-54, -54, -5, 54, 54, 3], [0.6, 0.6, 1.6], backend="torch")
    assert enc.input_grid.shape_zyx == (40, 1440, 1440) and enc.grid.shape_zyx == (5, 180, 180)
    assert enc.level_factors == [(1, 1, 1), (2, 2, 2), (4, 4, 4), (8, 8, 8)] and enc.neck_levels == [1, 2, 3]
    small = make_encoder()
    bad = Voxels(torch.zeros(1, 4), torch.zeros(1, 4, dtype=torch.long), (8, 32, 32), 1)
    with pytest.raises(ValueError, match="spatial_shape"):
        small(bad)
    with pytest.raises(ValueError, match="input_stride"):
        make_encoder(input_stride=[3, 4, 2])
    with pytest.raises(ValueError, match="neck_scales"):
        make_encoder(neck_scales=4)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="spconv"):
            make_encoder(backend="spconv")
