"""Center head: output layout, decoding of encoded ground truth, losses on tiny tensors."""
from __future__ import annotations

import math

import pytest
import torch

from unipad.boxes.coder import CenterBoxCoder
from unipad.boxes.nms import CircleNMS, RotatedNMS
from unipad.boxes.targets import CenterTargetAssigner, CenterTargets
from unipad.data.classes import DET_INDEX
from unipad.geometry import VolumeGrid
from unipad.heads.center_head import BEVNeck, CenterHead, HeadOutput
from unipad.losses.detection import detection_losses, gaussian_focal_terms
from unipad.types import VoxelVolume

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest: small ops run faster on one thread


GRID = VolumeGrid([-8.0, -8.0, -3.0, 8.0, 8.0, 3.0], [0.5, 0.5, 1.5])  # BEV 32 x 32, Z = 4


def _head(nms=None, **kw) -> CenterHead:
    coder = CenterBoxCoder(GRID)
    return CenterHead(8, coder, CenterTargetAssigner(coder), shared_channels=8, head_channels=4, nms=nms, **kw)


def _gt() -> tuple[torch.Tensor, torch.Tensor]:
    boxes = torch.tensor(
        [
            [1.3, -2.2, -0.8, 4.5, 1.9, 1.6, 0.3, 2.0, -1.0],  # car
            [-6.1, 5.3, 0.2, 0.7, 0.6, 1.8, -3.0, 0.5, 0.0],  # pedestrian
            [4.2, 4.9, -0.1, 0.4, 0.4, 1.0, 1.0, 0.0, 0.0],  # traffic cone (same task group as pedestrian)
            [-3.0, -6.0, -1.0, 11.0, 2.9, 3.5, math.pi / 2, -4.0, 0.5],  # bus
            [6.6, -6.6, -1.2, 0.5, 2.4, 1.0, -1.2, 0.0, 0.0],  # barrier
        ]
    )
    labels = torch.tensor([DET_INDEX[c] for c in ("car", "pedestrian", "traffic_cone", "bus", "barrier")])
    return boxes, labels


def _perfect_output(head: CenterHead, boxes: torch.Tensor, labels: torch.Tensor) -> HeadOutput:
    """Head maps that encode exactly the ground truth: logit +12 at centres, -12 elsewhere."""
    t = head.assigner([boxes], [labels])
    Y, X = head.coder.shape_yx
    heat = torch.full((1, 10, Y, X), -12.0)
    heat[t.heatmap == 1] = 12.0
    codes = torch.zeros(1, head.num_tasks, 10, Y * X)
    codes[t.batch, head.class_to_task[t.labels], :, t.index] = t.codes
    return HeadOutput(heat, codes.view(1, head.num_tasks, 10, Y, X))


def _match(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    order_a = torch.argsort(a[:, 0] * 1000 + a[:, 1])
    order_b = torch.argsort(b[:, 0] * 1000 + b[:, 1])
    return a[order_a], b[order_b]


@pytest.mark.parametrize("nms", [None, CircleNMS({"car": 2.0}), RotatedNMS(0.2)], ids=["none", "circle", "rotated"])
def test_decoding_encoded_ground_truth_returns_it(nms):
    head = _head(nms=nms)
    boxes, labels = _gt()
    dets = head.decode(_perfect_output(head, boxes, labels))
    assert len(dets) == 1
    d = dets[0]
    assert sorted(d.labels.tolist()) == sorted(labels.tolist())
    got, want = _match(torch.cat([d.boxes, d.labels[:, None].float()], 1), torch.cat([boxes, labels[:, None].float()], 1))
    assert torch.allclose(got, want, atol=1e-5)
    assert (d.scores > 0.99).all() and (d.scores[:-1] >= d.scores[1:]).all()


def test_decode_threshold_range_and_max_boxes():
    boxes, labels = _gt()
    head = _head(max_boxes=2)
    assert len(head.decode(_perfect_output(head, boxes, labels))[0].scores) == 2
    head = _head(post_center_range=[-8, -8, -3, 0, 8, 3])  # x < 0 only
    d = head.decode(_perfect_output(head, boxes, labels))[0]
    assert (d.boxes[:, 0] <= 0).all() and len(d.scores) == 2
    head = _head(score_threshold=0.5)
    out = _perfect_output(head, boxes, labels)
    out.heatmap[:] = -12.0
    assert len(head.decode(out)[0].scores) == 0


def test_peak_kernel_keeps_local_maxima_only():
    boxes, labels = _gt()
    head = _head(peak_kernel=3)
    t = head.assigner([boxes], [labels])
    out = _perfect_output(head, boxes, labels)
    out.heatmap = torch.logit(t.heatmap.clamp(1e-4, 1 - 1e-4))  # gaussian bumps: neighbours score high too
    d = head.decode(out)[0]
    assert sorted(d.labels[d.scores > 0.9].tolist()) == sorted(labels.tolist())
    assert len(d.scores) == len(labels)  # only the peaks survive the 3 x 3 max-pool


def test_head_layout_shapes_init_and_group_isolation():
    head = _head()
    bev = torch.randn(2, 8, 32, 32)
    out = head(bev)
    assert out.heatmap.shape == (2, 10, 32, 32) and out.codes.shape == (2, 6, 10, 32, 32)
    assert head.out.bias[head.heat_idx].allclose(torch.full((10,), -2.19))
    assert head.class_to_task.tolist()[DET_INDEX["construction_vehicle"]] == 1
    # the car heatmap comes from the first sub-head group only: changing another group leaves it unchanged
    P = head.group_out
    with torch.no_grad():
        head.out.weight[P : 2 * P] += 1.0  # group 1 = the car task's offset head
    out2 = head(bev)
    assert torch.equal(out2.heatmap, out.heatmap)
    assert not torch.equal(out2.codes[:, 0, :2], out.codes[:, 0, :2])
    assert torch.equal(out2.codes[:, 0, 2:], out.codes[:, 0, 2:])
    with pytest.raises(ValueError, match="every class exactly once"):
        CenterHead(8, head.coder, head.assigner, tasks=[["car"], ["car", "truck"]])


def test_bev_neck_collapses_height_into_channels():
    neck = BEVNeck(GRID, volume_channels=3, out_channels=5, num_layers=1)
    assert neck.in_channels == 12
    vol = VoxelVolume(torch.randn(2, 3, 4, 32, 32), GRID)
    assert neck(vol).shape == (2, 5, 32, 32)


def test_gaussian_focal_terms_known_values():
    logits = torch.tensor([0.0, 2.0, -1.0], dtype=torch.float64)
    target = torch.tensor([1.0, 0.5, 0.0], dtype=torch.float64)
    pos, neg = gaussian_focal_terms(logits, target)
    p = torch.sigmoid(logits)
    assert pos[0].item() == pytest.approx(-(1 - 0.5) ** 2 * math.log(0.5))
    assert pos[1:].eq(0).all() and neg[0] == 0
    assert neg[1].item() == pytest.approx(-(0.5 ** 4) * p[1].item() ** 2 * math.log(1 - p[1].item()))
    assert neg[2].item() == pytest.approx(-(p[2].item() ** 2) * math.log(1 - p[2].item()))


def test_detection_losses_normalise_per_task_group():
    B, Y, X = 1, 2, 3
    logits = torch.zeros(B, 10, Y, X, dtype=torch.float64)
    heat = torch.zeros_like(logits)
    heat[0, 0, 0, 0] = 1.0  # one car
    heat[0, 5, 1, 2] = 1.0  # one pedestrian
    codes = torch.zeros(B, 2, 10, Y, X, dtype=torch.float64)
    t = CenterTargets(heat, torch.tensor([0, 0]), torch.tensor([0, 5]), torch.tensor([0, 5]),
                      torch.ones(2, 10, dtype=torch.float64))
    class_to_task = [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]  # two groups of 5 classes
    out = detection_losses(logits, codes, t, class_to_task, code_weights=[1.0] * 8 + [0.5, 0.5])
    # bbox: each group has one object with L1 = 8 * 1 + 2 * 0.5 = 9 -> 9 + 9
    assert out["bbox"].item() == pytest.approx(18.0)
    # heatmap at p = 0.5: positives -(0.5^2) log 0.5; negatives -(0.5^2) log 0.5 per cell (target 0)
    unit = -(0.5 ** 2) * math.log(0.5)
    per_group = 1 * unit + (5 * Y * X - 1) * unit  # one positive, the rest negatives, / 1 object
    assert out["heatmap"].item() == pytest.approx(2 * per_group)
    out = detection_losses(logits.float().requires_grad_(), codes.float().requires_grad_(),
                           CenterTargets(heat.float(), torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long),
                                         torch.zeros(0, dtype=torch.long), torch.zeros(0, 10)), class_to_task)
    out["bbox"].backward()  # no object: zero loss that still backpropagates
    assert out["bbox"].item() == 0.0


def test_head_loss_backpropagates_and_learns():
    torch.manual_seed(0)
    head = _head()
    boxes, labels = _gt()
    bev = torch.randn(1, 8, 32, 32)
    opt = torch.optim.Adam(head.parameters(), lr=2e-2)
    first = None
    for _ in range(12):
        loss = sum(head.loss(head(bev), [boxes], [labels]).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else loss.item()
    assert loss.item() < 0.3 * first


def test_channels_last_bev_convs_equal_the_contiguous_ones_in_float64():
    """The head and neck run their convs on NHWC activations (the fast CPU path): outputs and input gradients
    equal the plain NCHW convs of the same modules to float64 rounding, in training mode (batch statistics)."""
    torch.manual_seed(0)
    neck = BEVNeck(GRID, volume_channels=3, out_channels=8, num_layers=2).double().train()
    head = _head(bev_neck=neck).double().train()
    vol = torch.randn(2, 3, 4, 32, 32, dtype=torch.float64, requires_grad=True)
    out = head(VoxelVolume(vol, GRID))
    (out.heatmap.square().sum() + out.codes.square().sum()).backward()
    grad = vol.grad.clone()

    ref_vol = vol.detach().clone().requires_grad_(True)
    y = head.out(head.hidden(head.shared(neck.layers(ref_vol.flatten(1, 2)))))  # NCHW all the way
    heat = y.index_select(1, head.heat_idx)
    codes = y.index_select(1, head.code_idx).view(2, head.num_tasks, 10, 32, 32)
    (heat.square().sum() + codes.square().sum()).backward()
    assert not y.is_contiguous(memory_format=torch.channels_last)
    assert torch.allclose(out.heatmap, heat, rtol=0, atol=1e-12) and torch.allclose(out.codes, codes, rtol=0, atol=1e-12)
    assert torch.allclose(grad, ref_vol.grad, rtol=0, atol=1e-12)
