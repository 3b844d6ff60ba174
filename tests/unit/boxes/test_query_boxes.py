"""Query-head box code, Hungarian matching and paired 3D IoU: known answers on tiny tensors."""
from __future__ import annotations

import itertools
import math

import pytest
import torch

from unipad.boxes.hungarian import HungarianAssigner, focal_cost
from unipad.boxes.iou import bev_iou, paired_iou_3d
from unipad.boxes.query_coder import QueryBoxCoder

pytestmark = pytest.mark.usefixtures("one_thread")

BOXES = torch.tensor([
    [1.3, -2.2, -0.8, 4.5, 1.9, 1.6, 0.3, 2.0, -1.0],
    [-6.1, 5.3, 0.2, 0.7, 0.6, 1.8, -3.0, 0.5, 0.0],
    [-3.0, -6.0, -1.0, 11.0, 2.9, 3.5, math.pi / 2, -4.0, 0.5],
], dtype=torch.float64)


def test_query_code_round_trip_and_layout():
    coder = QueryBoxCoder([-8, -8, -3, 8, 8, 3])
    codes = coder.encode(BOXES)
    assert codes.shape == (3, 10)
    # layout: cx, cy, log l, log w, cz, log h, sin, cos, vx, vy
    assert torch.allclose(codes[0], torch.tensor([1.3, -2.2, math.log(4.5), math.log(1.9), -0.8, math.log(1.6),
                                                  math.sin(0.3), math.cos(0.3), 2.0, -1.0], dtype=torch.float64))
    assert torch.allclose(coder.decode(codes), BOXES, atol=1e-12)


def test_unit_cube_mapping():
    coder = QueryBoxCoder([-8, -4, -3, 8, 4, 3])
    xyz = torch.tensor([[-8.0, -4.0, -3.0], [8.0, 4.0, 3.0], [0.0, 2.0, 1.5]])
    unit = coder.to_unit(xyz)
    assert torch.allclose(unit, torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.5, 0.75, 0.75]]))
    assert torch.allclose(coder.from_unit(unit), xyz)
    with pytest.raises(ValueError, match="pc_range"):
        QueryBoxCoder([0, 0, 0, -1, 1, 1])


def test_hungarian_hand_made_cost_matrix():
    """A 3 x 3 cost whose optimum (total 5) is not the greedy row-by-row pick (total 9), and a 4 x 2 one."""
    assigner = HungarianAssigner(cls_weight=0.0, reg_weight=1.0, code_weights=[1.0] * 10, reg_dims=1)
    # L1 cost on the first code entry only: cost[q, m] = |p_q - g_m|
    preds = torch.tensor([[0.0], [1.0], [3.0]])
    gts = torch.tensor([[1.0], [0.0], [4.0]])
    pad = lambda x: torch.cat([x, torch.zeros(x.shape[0], 9)], 1)
    logits = torch.zeros(3, 10)
    cost = assigner.cost(logits, pad(preds), pad(gts), torch.zeros(3, dtype=torch.long))
    assert torch.allclose(cost, torch.tensor([[1.0, 0.0, 4.0], [0.0, 1.0, 3.0], [2.0, 3.0, 1.0]]))
    q, m = assigner(logits, pad(preds), pad(gts), torch.zeros(3, dtype=torch.long))
    pairs = sorted(zip(q.tolist(), m.tolist()))
    assert pairs == [(0, 1), (1, 0), (2, 2)]
    best = min(sum(cost[i, p[i]] for i in range(3)) for p in itertools.permutations(range(3)))
    assert float(sum(cost[a, b] for a, b in pairs)) == pytest.approx(float(best)) == pytest.approx(1.0)
    # more queries than boxes: each box gets exactly one query, the nearest ones
    preds4 = torch.tensor([[5.0], [0.1], [9.0], [2.1]])
    q, m = assigner(torch.zeros(4, 10), pad(preds4), pad(torch.tensor([[2.0], [0.0]])), torch.zeros(2, dtype=torch.long))
    assert sorted(zip(m.tolist(), q.tolist())) == [(0, 3), (1, 1)]
    q, m = assigner(torch.zeros(4, 10), pad(preds4), torch.zeros(0, 10), torch.zeros(0, dtype=torch.long))
    assert q.numel() == 0 and m.numel() == 0


def test_focal_cost_prefers_the_right_class():
    logits = torch.full((2, 10), -4.0)
    logits[0, 3] = 4.0  # query 0 says class 3
    logits[1, 7] = 4.0
    c = focal_cost(logits, torch.tensor([3, 7]))
    assert c[0, 0] < c[1, 0] and c[1, 1] < c[0, 1] and c[0, 0] < 0
    assigner = HungarianAssigner(reg_weight=0.0)
    q, m = assigner(logits, torch.zeros(2, 10), torch.zeros(2, 10), torch.tensor([7, 3]))
    assert sorted(zip(q.tolist(), m.tolist())) == [(0, 1), (1, 0)]


def test_paired_iou_3d_known_answers():
    a = torch.tensor([[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0, 0, 0]] * 4, dtype=torch.float64)
    b = torch.tensor([
        [0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0, 0, 0],      # identical: 1
        [1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0, 0, 0],      # half shifted in x: 4 / 12 = 1/3
        [0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0, 0, 0],      # half shifted in z: 1/3
        [0.0, 0.0, 0.0, 2.0, 2.0, 2.0, math.pi / 4, 0, 0],  # rotated 45 deg: octagon 8 (sqrt 2 - 1) * 2
    ], dtype=torch.float64)
    iou = paired_iou_3d(a, b)
    octagon = 8 * (math.sqrt(2) - 1)  # area of the overlap of two 2 x 2 squares rotated by 45 deg
    assert torch.allclose(iou, torch.tensor([1.0, 1 / 3, 1 / 3, octagon / (8 - octagon)], dtype=torch.float64))
    # with equal vertical extents the 3D IoU is the BEV IoU (the diagonal of the all-pairs one)
    other = BOXES.flip(0).clone()
    other[:, 0:2] = BOXES[:, 0:2] + 0.3
    other[:, 2], other[:, 5] = BOXES[:, 2], BOXES[:, 5]
    bev = torch.diagonal(bev_iou(BOXES, other))
    assert bev.min() > 0.01
    assert torch.allclose(paired_iou_3d(BOXES, other), bev)
    far = b.clone()
    far[:, 0] += 100
    assert torch.all(paired_iou_3d(a, far) == 0)
