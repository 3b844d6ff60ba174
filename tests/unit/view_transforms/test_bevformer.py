"""BEVFormer-style view transform: shapes, known-answer sampling, visibility, camera averaging, gradients."""
from __future__ import annotations

import math

import pytest
import torch

from unipad.geometry import VolumeGrid, make_lidar2img, project_points
from unipad.view_transforms.bevformer import BEVFormerViewTransform, SpatialCrossAttention

# Tiny world: (Z, Y, X) = (2, 4, 4) voxels of 1 m; 24 x 32 pinhole images, f = 16, c = (16, 12).
GRID = VolumeGrid([-2.0, -2.0, -1.0, 2.0, 2.0, 1.0], [1.0, 1.0, 1.0])
H, W = 24, 32
# Camera axes (x right, y down, z forward) as columns in the LiDAR frame.
LOOK_X = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]  # looking along +x
LOOK_Y = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]  # looking along +y


def _cam(rot, pos) -> torch.Tensor:
    m = torch.eye(4, dtype=torch.float64)
    m[:3, :3] = torch.tensor(rot, dtype=torch.float64)
    m[:3, 3] = torch.tensor(pos, dtype=torch.float64)
    return m


def _lidar2img() -> torch.Tensor:
    """[2, 2, 4, 4]: cam 0 behind the grid looking +x, cam 1 beside it looking +y; frame 1 shifted."""
    c2l = torch.stack([
        torch.stack([_cam(LOOK_X, [-2.5, 0.0, 0.0]), _cam(LOOK_Y, [0.0, -2.5, 0.0])]),
        torch.stack([_cam(LOOK_X, [-2.7, 0.2, 0.1]), _cam(LOOK_Y, [0.3, -2.6, -0.1])]),
    ])
    k = torch.tensor([[16.0, 0.0, W / 2], [0.0, 16.0, H / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return make_lidar2img(k.expand(2, 2, 3, 3), c2l)


def _features(levels=((6, 8),), C: int = 3, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(2, 2, C, h, w, generator=g, dtype=torch.float64) for h, w in levels]


def _visibility(lidar2img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Independent reference: (uv [B, N, V, 2], visible [B, N, V]) of the voxel centres."""
    centres = GRID.voxel_centres(dtype=torch.float64).reshape(-1, 3)
    uv, z = project_points(centres, lidar2img)
    u, v = uv[..., 0], uv[..., 1]
    return uv, (z > 1e-5) & (u >= 0) & (u < W) & (v >= 0) & (v < H)


def _bilinear(fmap: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """Manual bilinear read of fmap [C, h, w] at continuous cell coords (x, y), centres at integers, zero outside."""
    C, h, w = fmap.shape
    x0, y0 = math.floor(x), math.floor(y)
    out = torch.zeros(C, dtype=fmap.dtype)
    for dy in (0, 1):
        for dx in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            wgt = (1 - abs(x - xi)) * (1 - abs(y - yi))
            if 0 <= xi < w and 0 <= yi < h:
                out += wgt * fmap[:, yi, xi]
    return out


def _vt(**kw) -> BEVFormerViewTransform:
    torch.manual_seed(0)
    args = {"embed_dims": 8, "num_heads": 2, "num_points": 3, "num_levels": 1, "num_layers": 1}
    args.update(kw)
    return BEVFormerViewTransform(GRID, 3, **args).double()


def _fix_attention(sca: SpatialCrossAttention, offset_cells: tuple[float, float]) -> None:
    """Constant sampling offset (in feature cells), uniform attention weights, identity output projection."""
    with torch.no_grad():
        sca.sampling_offsets.weight.zero_()
        sca.sampling_offsets.bias.copy_(torch.tensor(offset_cells, dtype=torch.float64).repeat(
            sca.sampling_offsets.bias.numel() // 2))
        sca.attention_weights.weight.zero_()
        sca.attention_weights.bias.zero_()
        sca.output_proj.weight.copy_(torch.eye(sca.embed_dims))
        sca.output_proj.bias.zero_()


def test_rig_has_voxels_seen_by_two_one_and_no_camera():
    _, vis = _visibility(_lidar2img())
    n = vis.sum(1)
    for b in range(2):
        assert (n[b] == 2).any() and (n[b] == 1).any() and (n[b] == 0).any()


@pytest.mark.parametrize("out_channels", [None, 5])
def test_output_shape_and_fields(out_channels):
    vt = _vt(num_levels=2, num_layers=2, out_channels=out_channels)
    out = vt(_features(((6, 8), (3, 4))), _lidar2img(), (H, W))
    assert out.volume.shape == (2, out_channels or 8, 2, 4, 4)
    assert out.volume.dtype == torch.float64 and torch.isfinite(out.volume).all()
    assert out.depth_logits is None and out.depth_bins is None


def test_volume_convs_follow_the_attention_and_are_optional_at_hand_off():
    plain, convs = _vt(), _vt(num_convs=2)
    assert isinstance(plain.convs, torch.nn.Identity) and len(convs.convs) == 6  # 2 x (Conv3d, BN, ReLU)
    out = convs(_features(((6, 8),)), _lidar2img(), (H, W)).volume
    assert out.shape == (2, 8, 2, 4, 4) and (out >= 0).all()  # ends in a ReLU
    fresh = [k for k in convs.state_dict() if k.startswith(convs.handoff_optional_prefixes)]
    assert sorted(set(convs.state_dict()) - set(plain.state_dict())) == sorted(fresh)


def test_bad_inputs_raise():
    vt = _vt(num_levels=2)
    with pytest.raises(ValueError, match="num_levels"):
        vt(_features(), _lidar2img(), (H, W))
    with pytest.raises(ValueError, match="channels"):
        vt(_features(((6, 8), (3, 4)), C=4), _lidar2img(), (H, W))
    with pytest.raises(ValueError, match="lidar2img"):
        vt(_features(((6, 8), (3, 4))), _lidar2img()[..., :3, :], (H, W))
    with pytest.raises(ValueError, match="num_heads"):
        BEVFormerViewTransform(GRID, 3, embed_dims=6, num_heads=4)


@pytest.mark.parametrize("offset_cells", [(0.0, 0.0), (0.7, -0.4)])
def test_known_answer_bilinear_sample_averaged_over_levels_and_cameras(offset_cells):
    """Uniform weights + constant offset: mean over levels and visible cameras of a manual bilinear read."""
    levels = ((6, 8), (3, 4))
    vt = _vt(num_levels=2)
    sca = vt.layers[0].cross_attn
    _fix_attention(sca, offset_cells)
    feats, l2i = _features(levels), _lidar2img()
    ref, visible = vt.reference_points(l2i, (H, W))
    values = sca.project_values(feats)
    query = torch.randn(2, GRID.shape_zyx[0] * 16, 8, dtype=torch.float64)
    got = sca(query, torch.zeros_like(query[0]), values, ref, visible)

    uv, vis = _visibility(l2i)
    assert torch.equal(vis, visible)
    Wv, bv = sca.value_proj.weight, sca.value_proj.bias
    expect = torch.zeros_like(got)
    for b in range(2):
        for v in range(query.shape[1]):
            cams = [n for n in range(2) if vis[b, n, v]]
            for n in cams:
                u, vv = uv[b, n, v].tolist()
                for f, (h, w) in zip(feats, levels):
                    vmap = torch.einsum("oc,chw->ohw", Wv, f[b, n]) + bv[:, None, None]
                    x = u * w / W - 0.5 + offset_cells[0]
                    y = vv * h / H - 0.5 + offset_cells[1]
                    expect[b, v] += _bilinear(vmap, x, y) / (len(levels) * len(cams))
    torch.testing.assert_close(got, expect, rtol=1e-10, atol=1e-10)


def test_two_camera_average_equals_mean_of_single_camera_reads():
    vt = _vt()
    sca = vt.layers[0].cross_attn
    with torch.no_grad():  # keep the learned-style (non-trivial) offsets, but make the output projection linear-only
        sca.output_proj.bias.zero_()
    feats, l2i = _features(), _lidar2img()
    ref, visible = vt.reference_points(l2i, (H, W))
    values = sca.project_values(feats)
    query = torch.randn(2, 32, 8, dtype=torch.float64)
    pos = torch.randn(32, 8, dtype=torch.float64)
    both = sca(query, pos, values, ref, visible)
    only = [sca(query, pos, values, ref, visible & (torch.arange(2)[None, :, None] == n)) for n in range(2)]
    two = visible.all(1)
    one0 = visible[:, 0] & ~visible[:, 1]
    assert two.any() and one0.any()
    torch.testing.assert_close(both[two], 0.5 * (only[0][two] + only[1][two]), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(both[one0], only[0][one0], rtol=1e-10, atol=1e-12)
    assert both[two].abs().max() > 1e-3


def test_invisible_voxels_get_no_image_contribution():
    vt = _vt(num_levels=2, num_layers=2)
    l2i = _lidar2img()
    feats = _features(((6, 8), (3, 4)))
    other = [3.0 * f + torch.randn_like(f) for f in feats]
    a = vt(feats, l2i, (H, W)).volume.flatten(2)  # [B, C, V]
    b = vt(other, l2i, (H, W)).volume.flatten(2)
    _, vis = _visibility(l2i)
    unseen = ~vis.any(1)  # [B, V]
    for i in range(2):
        torch.testing.assert_close(a[i][:, unseen[i]], b[i][:, unseen[i]], rtol=0, atol=0)
        assert (a[i][:, ~unseen[i]] - b[i][:, ~unseen[i]]).abs().amax(0).min() > 1e-6
    # and the cross-attention output itself is exactly zero there
    sca = vt.layers[0].cross_attn
    ref, visible = vt.reference_points(l2i, (H, W))
    q = torch.randn(2, 32, 8, dtype=torch.float64)
    out = sca(q, torch.zeros(32, 8, dtype=torch.float64), sca.project_values(feats), ref, visible)
    assert torch.all(out[unseen] == 0)


def test_chunked_matches_unchunked_with_gradients():
    feats = _features(((6, 8), (3, 4)))
    outs, grads = [], []
    for chunk in (None, 3):
        vt = _vt(num_levels=2, chunk_size=chunk)
        f = [x.clone().requires_grad_(True) for x in feats]
        vol = vt(f, _lidar2img(), (H, W)).volume
        vol.square().sum().backward()
        outs.append(vol.detach())
        grads.append([x.grad for x in f] + [p.grad for p in vt.parameters()])
    torch.testing.assert_close(outs[0], outs[1], rtol=1e-10, atol=1e-12)
    for g0, g1 in zip(*grads):
        torch.testing.assert_close(g0, g1, rtol=1e-9, atol=1e-12)


def test_gradients_reach_features_and_every_parameter():
    vt = _vt(num_levels=2, num_layers=2, out_channels=4)
    # At initialisation the offset/weight Linear layers have zero weights (Deformable-DETR init), so the
    # positional embedding gets its first gradient only after one optimiser step; emulate a trained state.
    with torch.no_grad():
        for layer in vt.layers:
            layer.cross_attn.sampling_offsets.weight.normal_(std=0.1)
            layer.cross_attn.attention_weights.weight.normal_(std=0.1)
    feats = [f.requires_grad_(True) for f in _features(((6, 8), (3, 4)))]
    vt(feats, _lidar2img(), (H, W)).volume.square().sum().backward()
    for i, f in enumerate(feats):
        assert f.grad is not None and f.grad.abs().sum() > 0, f"no gradient to features[{i}]"
    for name, p in vt.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, f"zero gradient for {name}"


def test_no_voxel_visible_gives_query_path_only_and_keeps_parameters_in_graph():
    vt = _vt()
    l2i = _lidar2img().clone()
    l2i[..., 2, 3] -= 100.0  # every centre gets negative camera depth
    feats = [f.requires_grad_(True) for f in _features()]
    vol = vt(feats, l2i, (H, W)).volume
    vol.sum().backward()
    assert torch.all(feats[0].grad == 0)
    assert all(p.grad is not None for p in vt.parameters())
    other = vt([2.0 * f.detach() for f in feats], l2i, (H, W)).volume
    torch.testing.assert_close(vol.detach(), other, rtol=0, atol=0)
