"""SpUNet-v1m1's learnable mask token (``mtoken``) with the per-voxel mask, and its any-int input stride."""
from __future__ import annotations

import pytest
import torch

from unipad.artifacts.export import export_pretrained
from unipad.artifacts.handoff import load_pretrained
from unipad.encoders.lidar_branch import LidarBranch
from unipad.encoders.lidar_voxelnet import LidarVoxelEncoder
from unipad.encoders.spunet_v1m1 import SpUNetV1m1Encoder
from unipad.geometry import VolumeGrid, Voxels, voxelize
from unipad.masking.voxel_random import RandomVoxelMask
from unipad.types import SensorBatch

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest: small ops run faster on one thread

RANGE, UNIFIED = (-3, -5, -1, 3, 5, 2), (2, 2, 1)


def _tiny(stride=(2, 2, 2), pc_range=RANGE, voxel=UNIFIED) -> SpUNetV1m1Encoder:
    return SpUNetV1m1Encoder(pc_range, voxel, stride, in_channels=4, base_channels=4, channels=[4, 8],
                             blocks_per_stage=1, decoder_channels=[8, 6], decoder_blocks=1, out_channels=3,
                             backend="torch")


def _voxels(enc: SpUNetV1m1Encoder, per_frame: int = 30, batch: int = 2) -> Voxels:
    gen = torch.Generator().manual_seed(0)
    Z, Y, X = enc.input_grid.shape_zyx
    keys = torch.cat([torch.randperm(Z * Y * X, generator=gen)[:per_frame] + b * Z * Y * X for b in range(batch)])
    keys = keys.sort().values
    coords = torch.stack([keys // (Z * Y * X), keys // (Y * X) % Z, keys // X % Y, keys % X], 1)
    return Voxels(torch.randn(len(keys), 4, generator=gen), coords, (Z, Y, X), batch)


def _stem_input(enc: SpUNetV1m1Encoder) -> dict:
    seen = {}
    enc.conv_input.register_forward_pre_hook(lambda m, args: seen.__setitem__("f", enc.ops.features(args[0])))
    return seen


def test_token_replaces_exactly_the_masked_rows_and_gets_the_gradient():
    enc = _tiny()
    vox = _voxels(enc)
    vox = Voxels(vox.features.requires_grad_(), vox.coords, vox.spatial_shape, vox.batch_size)
    rows = RandomVoxelMask(0.5, [2, 2, 2])(vox, torch.Generator().manual_seed(1)).token_rows
    assert 0 < int(rows.sum()) < len(rows)
    seen = _stem_input(enc)
    (enc(vox, token_rows=rows) ** 2).sum().backward()
    f = seen["f"]
    assert torch.equal(f[rows], enc.mtoken.detach().expand(int(rows.sum()), 4))
    assert torch.equal(f[~rows], vox.features[~rows].detach())
    assert enc.mtoken.grad is not None and enc.mtoken.grad.abs().sum() > 0
    assert (vox.features.grad[rows] == 0).all() and (vox.features.grad[~rows].abs().sum(1) > 0).all()


def test_without_masked_rows_the_encoder_is_unchanged():
    enc = _tiny().eval()
    vox = _voxels(enc)
    none = torch.zeros(vox.features.shape[0], dtype=torch.bool)
    assert torch.equal(enc(vox), enc(vox, token_rows=none))
    with pytest.raises(ValueError, match=r"token_rows: expected a \[60\] bool tensor"):
        enc(vox, token_rows=none[:-1])


def test_state_dict_carries_the_token_through_export_and_handoff(tmp_path):
    pre = _tiny()
    assert pre.state_dict()["mtoken"].shape == (1, 4) and 0 < pre.mtoken.abs().max() <= 0.02
    with torch.no_grad():
        pre.mtoken.fill_(0.5)
    export_pretrained(tmp_path / "pretrained.pt", {"lidar_encoder": pre}, None)
    fresh = _tiny()
    report = load_pretrained(tmp_path / "pretrained.pt", {"lidar_encoder": fresh}, strict=True)
    assert torch.equal(fresh.mtoken, pre.mtoken) and report.fresh["lidar_encoder"] == []
    # weights without a token (Pointcept's, older exports) still load strictly; the token stays at its init
    old = {k: v for k, v in pre.state_dict().items() if k != "mtoken"}
    export_pretrained(tmp_path / "old.pt", {"lidar_encoder": _Holder(old)}, None)
    other = _tiny()
    init = other.mtoken.detach().clone()
    report = load_pretrained(tmp_path / "old.pt", {"lidar_encoder": other}, strict=True)
    assert report.fresh["lidar_encoder"] == ["mtoken"] and torch.equal(other.mtoken, init)


class _Holder(torch.nn.Module):
    """A module whose state dict is the given one (an export made without the token)."""

    def __init__(self, sd):
        super().__init__()
        self.sd = sd

    def state_dict(self, *args, **kwargs):
        return dict(self.sd)


def _points(n=600, seed=0):
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(RANGE[:3], dtype=torch.float), torch.tensor(RANGE[3:], dtype=torch.float)
    xyz = lo + (hi - lo) * (0.02 + 0.96 * torch.rand(n, 3, generator=g))
    return SensorBatch(points=torch.cat([xyz, torch.rand(n, 1, generator=g)], 1),
                       points_batch=(torch.arange(n) >= n // 2).long(), meta=[{}, {}])


def test_branch_hands_the_kept_masked_voxels_to_the_token():
    grid = VolumeGrid(RANGE, UNIFIED)
    enc = _tiny()
    mask = RandomVoxelMask(0.8, [2, 2, 2])
    branch = LidarBranch(grid, enc, [2, 2, 2], mask=mask, point_features=4)
    seen = _stem_input(enc)
    batch = _points()
    out = branch(batch, torch.Generator().manual_seed(2))
    vox = voxelize(batch.points, batch.points_batch, branch.input_grid, batch.batch_size)
    expected = mask(vox, torch.Generator().manual_seed(2))  # the branch's draw: the same generator state
    is_token = (seen["f"] == enc.mtoken.detach()).all(1)
    assert len(is_token) == len(vox.coords) > 100 and torch.equal(is_token, expected.token_rows)
    assert torch.equal(out.masked, expected.masked_blocks)  # one unified voxel per map cell: the map as is
    with pytest.raises(ValueError, match="mask.keep_masked=true: the LiDAR encoder LidarVoxelEncoder has no mask"):
        LidarBranch(grid, LidarVoxelEncoder(RANGE, UNIFIED, [2, 2, 2], in_channels=4, channels=[4], out_channels=3,
                                            neck_scales=1, backend="torch"), [2, 2, 2], mask=mask)
    with pytest.raises(ValueError, match=r"mask.block_size.x=3: expected a multiple of encoder.input_stride.x=2"):
        LidarBranch(grid, enc, [2, 2, 2], mask=RandomVoxelMask(0.8, [3, 2, 2]))


def test_drop_mode_feeds_any_encoder_only_the_unmasked_voxels():
    grid = VolumeGrid(RANGE, UNIFIED)
    enc = LidarVoxelEncoder(RANGE, UNIFIED, [2, 2, 2], in_channels=4, channels=[4], out_channels=3, neck_scales=1,
                            backend="torch")
    mask = RandomVoxelMask(0.8, [2, 2, 2], keep_masked=False)
    branch = LidarBranch(grid, enc, [2, 2, 2], mask=mask, point_features=4)
    seen = {}
    enc.register_forward_pre_hook(lambda m, args: seen.__setitem__("vox", args[0]))
    batch = _points()
    out = branch(batch, torch.Generator().manual_seed(4))
    vox = voxelize(batch.points, batch.points_batch, branch.input_grid, batch.batch_size)
    expected = mask(vox, torch.Generator().manual_seed(4))
    assert torch.equal(seen["vox"].coords, vox.coords[expected.voxel_keep]) and torch.equal(out.masked,
                                                                                             expected.masked_blocks)


def test_stride_12_12_32_the_paper_fine_tune_grid_runs_and_keeps_every_site():
    # two unified voxels of 0.6 x 0.6 x 1.6 m per axis in x, y; input voxels 0.05 m on every axis
    enc = _tiny((12, 12, 32), (0.0, 0.0, 0.0, 1.2, 1.2, 1.6), (0.6, 0.6, 1.6)).eval()
    assert enc.input_grid.shape_zyx == (32, 24, 24)
    assert enc.input_grid.voxel_size == pytest.approx([0.05, 0.05, 0.05])
    vox = _voxels(enc, per_frame=40)
    levels = enc.forward_levels(vox)
    assert torch.equal(enc.ops.coords(levels[0]), vox.coords)  # padded to 32 x 32 x 32: no site lost
    vol = enc(vox)
    assert vol.shape == (2, 3, 1, 2, 2)
    # the neck: the U-Net output averaged over the 32 x 12 x 12 input voxels of each unified voxel
    f = enc.forward_unet(vox)
    cell = torch.cat([vox.coords[:, :1], vox.coords[:, 1:] // torch.tensor([32, 12, 12])], 1)
    expected = torch.zeros_like(vol)
    for c in cell.unique(dim=0):
        h = enc.neck[0](f[(cell == c).all(1)].mean(0)) / (1 + 1e-3) ** 0.5  # BN at its initial statistics
        expected[c[0], :, c[1], c[2], c[3]] = torch.relu(h)
    assert len(cell.unique(dim=0)) == 8 and torch.allclose(vol, expected, rtol=1e-5, atol=1e-6)
    SpUNetV1m1Encoder((0, 0, 0, 1.2, 1.2, 1.6), (0.6, 0.6, 1.6), (12, 12, 32), channels=[4, 4, 4], base_channels=4,
                      decoder_channels=[4, 4, 4], neck_scales=3, backend="torch")  # 4 divides 12
    with pytest.raises(ValueError, match=r"neck_scales=4: decoder level 3 \(8 input voxels per axis\) does not "
                                         r"divide input_stride=\[12, 12, 32\]"):
        SpUNetV1m1Encoder((0, 0, 0, 1.2, 1.2, 1.6), (0.6, 0.6, 1.6), (12, 12, 32), channels=[4, 4, 4, 4],
                          base_channels=4, decoder_channels=[4, 4, 4, 4], neck_scales=4, backend="torch")



def test_the_composed_run_builds_and_one_step_trains_the_token(test_cfg):
    """preset=test encoder=spunet_v1m1 mask=voxel_random, built as train.py builds it (data module and task from the
    composed config): one masked forward on a real batch, a backward and an optimiser step move the token.
    (The full ``python train.py`` of this config: see the report of issue #32; 9 s wall, mostly imports.)"""
    from hydra.utils import instantiate

    cfg = test_cfg("encoder=spunet_v1m1", "mask=voxel_random", "logger=none")
    data = instantiate(cfg.data)
    data.setup("fit")
    batch = next(iter(data.train_dataloader()))
    task = instantiate(cfg.task).train()
    branch = task.branches["lidar"]
    assert isinstance(branch.mask, RandomVoxelMask) and branch.mask.keep_masked
    seen = _stem_input(branch.encoder)
    out = branch(batch, torch.Generator().manual_seed(0))
    assert (seen["f"] == branch.encoder.mtoken.detach()).all(1).float().mean() == pytest.approx(0.8, abs=0.01)
    before = branch.encoder.mtoken.detach().clone()
    opt = torch.optim.SGD([branch.encoder.mtoken], lr=1.0)
    out.volume.features.square().mean().backward()
    opt.step()
    assert branch.encoder.mtoken.grad.abs().sum() > 0 and not torch.equal(branch.encoder.mtoken.detach(), before)
