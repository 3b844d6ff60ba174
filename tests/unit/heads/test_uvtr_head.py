"""UVTR query head: volume sampling, denoising mask, decoding, matching losses (known answers, tiny tensors)."""
from __future__ import annotations

import math

import pytest
import torch

from unipad.boxes.hungarian import HungarianAssigner
from unipad.boxes.query_coder import QueryBoxCoder
from unipad.data.classes import DET_INDEX
from unipad.geometry import VolumeGrid
from unipad.heads.uvtr_head import NUM_CLASSES, QueryHeadOutput, UVTRHead, VolumeCrossAttention, sample_volume
from unipad.types import VoxelVolume

pytestmark = pytest.mark.usefixtures("one_thread")

RANGE = [-8.0, -6.0, -2.0, 8.0, 6.0, 2.0]
GRID = VolumeGrid(RANGE, [2.0, 2.0, 1.0])  # X 8, Y 6, Z 4


def _head(**kw) -> UVTRHead:
    args = {"embed_dims": 16, "num_queries": 12, "num_layers": 2, "num_heads": 2, "ffn_channels": 32, "dropout": 0.0}
    args.update(kw)
    return UVTRHead(4, RANGE, HungarianAssigner(), **args)


def _gt():
    boxes = torch.tensor([[1.3, -2.2, -0.8, 4.5, 1.9, 1.6, 0.3, 2.0, -1.0],
                          [-5.1, 3.3, 0.2, 0.7, 0.6, 1.8, -3.0, 0.5, 0.0]])
    labels = torch.tensor([DET_INDEX["car"], DET_INDEX["pedestrian"]])
    return boxes, labels


def _linear_volume(a=(0.5, -1.25, 2.0), d=0.75) -> tuple[torch.Tensor, callable]:
    """A 2-channel volume whose channel 0 is a x + b y + c z + d at the voxel centres (channel 1: its negative)."""
    Z, Y, X = GRID.shape_zyx
    vs = GRID.voxel_size
    z = RANGE[2] + (torch.arange(Z, dtype=torch.float64) + 0.5) * vs[2]
    y = RANGE[1] + (torch.arange(Y, dtype=torch.float64) + 0.5) * vs[1]
    x = RANGE[0] + (torch.arange(X, dtype=torch.float64) + 0.5) * vs[0]
    zz, yy, xx = torch.meshgrid(z, y, x, indexing="ij")
    f = lambda px, py, pz: a[0] * px + a[1] * py + a[2] * pz + d
    vol = torch.stack([f(xx, yy, zz), -f(xx, yy, zz)])[None]  # [1, 2, Z, Y, X]
    return vol, f


def test_volume_sample_of_a_linear_field_is_exact():
    vol, f = _linear_volume()
    coder = QueryBoxCoder(RANGE)
    # points between voxel centres (trilinear interpolation of a linear field is exact there)
    pts = torch.tensor([[0.3, -1.7, 0.2], [-6.0, 4.1, -1.4], [6.9, -4.9, 1.49], [1.0, 1.0, 0.0]], dtype=torch.float64)
    got = sample_volume(vol, coder.to_unit(pts)[None])[0]  # [Q, 2]
    want = f(pts[:, 0], pts[:, 1], pts[:, 2])
    assert torch.allclose(got[:, 0], want, atol=1e-12) and torch.allclose(got[:, 1], -want, atol=1e-12)
    # a BEV map [B, C, Y, X] is sampled bilinearly at (x, y): the z = 0 slice of the same field
    bev = vol[:, :, 1:3].mean(2)  # the field at z = 0 (mean of the slices at z = -0.5 and 0.5)
    got = sample_volume(bev, coder.to_unit(pts)[None])[0]
    assert torch.allclose(got[:, 0], f(pts[:, 0], pts[:, 1], torch.zeros(4, dtype=torch.float64)), atol=1e-12)
    # outside the volume: zero padding
    out = sample_volume(vol, torch.tensor([[[1.5, 0.5, 0.5]]], dtype=torch.float64))
    assert torch.all(out == 0)


def test_cross_attention_adds_weighted_projected_sample_and_position():
    vol, f = _linear_volume()
    attn = VolumeCrossAttention(2, 4, dropout=0.0).double()
    with torch.no_grad():
        attn.output_proj.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 0.0]]))
        attn.output_proj.bias.zero_()
    coder = QueryBoxCoder(RANGE)
    pts = torch.tensor([[[0.3, -1.7, 0.2]]], dtype=torch.float64)
    unit = coder.to_unit(pts)
    logits = torch.log(unit / (1 - unit))
    query = torch.randn(1, 1, 4, dtype=torch.float64)
    out = attn(query, torch.zeros_like(query), logits, vol)
    v = float(f(*pts[0, 0]))
    # initial attention weight: sigmoid(0) = 0.5 for every query
    sample = 0.5 * torch.tensor([v, -v, 0.0, 2 * v], dtype=torch.float64)
    assert torch.allclose(out[0, 0], sample + query[0, 0] + attn.position_encoder(logits)[0, 0], atol=1e-12)


def test_denoising_mask_blocks_what_it_must():
    head = _head(num_queries=12, dn_groups=3)
    boxes, labels = _gt()
    made = head.denoising([boxes, boxes[:1]], [labels, labels[:1]])
    ref, dn = made
    most, groups = 2, 3
    assert dn.pad == most * groups and ref.shape == (2, dn.pad, 3)
    assert dn.batch.numel() == groups * 3  # (2 + 1 boxes) per copy
    m = dn.attn_mask
    T = dn.pad + 12
    assert m.shape == (T, T)
    assert m[dn.pad:, :dn.pad].all() and not m[dn.pad:, dn.pad:].any()  # matching: never the denoising queries
    assert not m[:dn.pad, dn.pad:].any()  # denoising queries see the matching ones
    for g in range(groups):
        for h in range(groups):
            block = m[g * most:(g + 1) * most, h * most:(h + 1) * most]
            assert bool(block.all()) == (g != h) and bool(block.any()) == (g != h)
    # the jittered centres stay inside their box (noise scale 1: at most half a size away)
    centre = head.coder.from_unit(ref[dn.batch, dn.slot])
    assert torch.all((centre - dn.boxes[:, :3]).abs() <= dn.boxes[:, 3:6] / 2 + 1e-5)
    # no boxes, or no room for one copy: no denoising
    assert head.denoising([torch.zeros(0, 9)], [torch.zeros(0, dtype=torch.long)]) is None
    many = torch.zeros(13, 9)
    many[:, 3:6] = 1
    assert head.denoising([many], [torch.zeros(13, dtype=torch.long)]) is None


def test_denoising_labels_background_beyond_split():
    head = _head(num_queries=200, dn_groups=50, dn_split=0.75)
    torch.manual_seed(0)
    boxes, labels = _gt()
    _, dn = head.denoising([boxes], [labels])
    bg = dn.labels == NUM_CLASSES
    # a share of copies near the volume of the ball of radius 0.75 inside the cube [-1, 1]^3 are positive
    share = 1 - bg.float().mean()
    assert 0.1 < float(share) < 0.4  # expected pi/6 * 0.75^3 = 0.22
    assert torch.equal(dn.labels[~bg], labels.repeat(50)[~bg])


def test_training_forward_splits_matching_and_denoising_queries():
    head = _head().train()
    boxes, labels = _gt()
    vol = VoxelVolume(torch.randn(2, 4, *GRID.shape_zyx), GRID)
    out = head(vol, [boxes, boxes[:1]], [labels, labels[:1]])
    assert out.logits.shape == (2, 2, 12, 10) and out.codes.shape == (2, 2, 12, 10) and out.iou.shape == (2, 2, 12)
    assert out.dn is not None and out.dn_logits.shape[2] == out.dn.pad
    terms = head.loss(out, [boxes, boxes[:1]], [labels, labels[:1]])
    assert set(terms) == {"cls", "bbox", "iou", "dn_cls", "dn_bbox", "dn_iou"}
    sum(terms.values()).backward()
    assert head.reference_points.weight.grad is not None and head.reference_points.weight.grad.abs().sum() > 0
    head.eval()
    out = head(vol, [boxes, boxes[:1]], [labels, labels[:1]])  # evaluation: no denoising queries
    assert out.dn is None and out.dn_logits is None
    # predicted centres stay inside the volume (sigmoid over pc_range)
    c = out.codes[..., [0, 1, 4]]
    assert torch.all(c >= torch.tensor([-8.0, -6.0, -2.0])) and torch.all(c <= torch.tensor([8.0, 6.0, 2.0]))


def _perfect(head: UVTRHead, boxes, labels, Q: int = 12) -> QueryHeadOutput:
    """One layer whose queries 3 and 7 hold the ground truth exactly; the rest background."""
    logits = torch.full((1, 1, Q, 10), -9.0)
    codes = torch.zeros(1, 1, Q, 10)
    codes[..., 2:4] = 0.0
    codes[..., 7] = 1.0
    iou = torch.full((1, 1, Q), -0.5)  # predicted IoU 0.25
    for q, (b, lab) in zip((3, 7), zip(boxes, labels)):
        logits[0, 0, q, lab] = 9.0
        codes[0, 0, q] = head.coder.encode(b)
        iou[0, 0, q] = 1.0
    return QueryHeadOutput(logits, codes, iou)


def test_decode_perfect_output_gives_the_boxes_without_nms():
    head = _head(max_boxes=5)
    boxes, labels = _gt()
    dets = head.decode(_perfect(head, boxes, labels))[0]
    assert len(dets.scores) == 5  # top max_boxes (query, class) pairs, no NMS
    assert torch.allclose(dets.boxes[:2, :7], boxes[:, :7], atol=1e-5) or torch.allclose(
        dets.boxes[:2, :7], boxes.flip(0)[:, :7], atol=1e-5)
    assert sorted(dets.labels[:2].tolist()) == sorted(labels.tolist())
    assert dets.scores[1] > 0.99 and dets.scores[2] < 1e-2  # sqrt(class x IoU)
    dup = _perfect(head, boxes, labels)
    dup.logits[0, 0, 5], dup.codes[0, 0, 5], dup.iou[0, 0, 5] = dup.logits[0, 0, 3], dup.codes[0, 0, 3], 1.0
    d = head.decode(dup)[0]
    assert int((d.scores > 0.99).sum()) == 3  # a duplicate is kept: no NMS
    zero = _perfect(head, boxes, labels)
    zero.iou[0, 0, 3] = -1.0  # predicted IoU 0 -> score 0 -> dropped (score_threshold 0)
    assert len(head.decode(zero)[0].scores) == 4
    far = _perfect(head, boxes, labels)
    far.codes[0, 0, 3, 4] = 50.0  # centre z outside post_center_range
    assert len(_head(max_boxes=5, post_center_range=[-60, -60, -10, 60, 60, 10]).decode(far)[0].scores) == 4


def test_loss_is_zero_for_a_perfect_prediction_and_invariant_to_query_order():
    head = _head()
    boxes, labels = _gt()
    out = _perfect(head, boxes, labels)
    t = head.loss(out, [boxes], [labels])
    assert float(t["bbox"]) == pytest.approx(0.0, abs=1e-5) and float(t["iou"]) == pytest.approx(0.0, abs=1e-5)
    assert float(t["cls"]) < 1e-3
    perm = torch.randperm(12)
    shuffled = QueryHeadOutput(out.logits[:, :, perm], out.codes[:, :, perm], out.iou[:, :, perm])
    s = head.loss(shuffled, [boxes], [labels])
    assert all(float(s[k]) == pytest.approx(float(t[k]), abs=1e-6) for k in t)
    wrong = _perfect(head, boxes, labels)
    wrong.codes[0, 0, 3, 0] += 1.0  # 1 m off in x: L1 = code weight 2 x 1 m / 2 boxes x loss weight 0.25
    assert float(head.loss(wrong, [boxes], [labels])["bbox"]) == pytest.approx(2 * 1.0 / 2 * 0.25, rel=1e-5)


def test_bad_configuration_is_one_line():
    with pytest.raises(ValueError, match="embed_dims=10: expected a multiple of head.num_heads=4"):
        _head(embed_dims=10, num_heads=4)
    with pytest.raises(ValueError, match="head.loss_weights"):
        _head(loss_weights={"giou": 1.0})
    with pytest.raises(ValueError, match="iou_score_power"):
        _head(iou_score_power=2.0)
    with pytest.raises(ValueError, match="volume"):
        sample_volume(torch.zeros(2, 3), torch.zeros(1, 1, 3))


def test_without_iou_branch_scores_are_class_probabilities():
    head = _head(loss_weights={"iou": 0.0})
    assert head.iou_branches is None and head.iou_score_power == 0.0
    vol = VoxelVolume(torch.randn(1, 4, *GRID.shape_zyx), GRID)
    out = head.eval()(vol)
    assert out.iou is None
    d = head.decode(out)[0]
    assert torch.allclose(d.scores, out.logits[-1, 0].sigmoid().flatten().topk(len(d.scores)).values)
    assert math.isclose(float(head.cls_branches[0][-1].bias[0].detach()), -math.log(99), rel_tol=1e-6)


def test_boxes_outside_the_volume_are_left_out_of_matching_and_denoising():
    head = _head()
    boxes, labels = _gt()
    outside = torch.tensor([[30.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]])  # x beyond pc_range (+-8 m)
    allb, alll = torch.cat([boxes, outside]), torch.cat([labels, torch.tensor([0])])
    kept, kept_labels = head.in_range([allb], [alll])
    assert torch.equal(kept[0], boxes) and torch.equal(kept_labels[0], labels)
    out = _perfect(head, boxes, labels)
    t_in, t_all = head.loss(out, [boxes], [labels]), head.loss(out, [allb], [alll])
    assert all(float(t_in[k]) == pytest.approx(float(t_all[k])) for k in t_in)
    _, dn = head.train().denoising(*head.in_range([allb], [alll]))
    assert dn.boxes.shape[0] % 2 == 0 and torch.all(dn.boxes[:, 0] < 8)


def test_training_forward_and_loss_under_bf16_autocast():
    """trainer.precision=bf16-mixed: the linear layers run in bf16, the box codes stay float32 (the reference
    points' dtype), and the loss backpropagates."""
    head = _head().train()
    boxes, labels = _gt()
    vol = VoxelVolume(torch.randn(2, 4, *GRID.shape_zyx), GRID)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = head(vol, [boxes, boxes[:1]], [labels, labels[:1]])
        terms = head.loss(out, [boxes, boxes[:1]], [labels, labels[:1]])
    assert out.codes.dtype == torch.float32 and out.logits.dtype == torch.bfloat16
    total = sum(terms.values())
    assert torch.isfinite(total)
    total.backward()
    assert head.reference_points.weight.grad is not None and torch.isfinite(head.reference_points.weight.grad).all()
