"""One-to-one assignment of query predictions to ground-truth boxes (DETR's Hungarian matching).

Cost of query q for box m = ``cls_weight`` x focal cost of q's logits at m's class + ``reg_weight`` x
L1 distance of q's code to m's code over the first ``reg_dims`` code entries (centre, log sizes,
yaw sin/cos; not velocity), both scaled by ``code_weights`` (the official UVTR assigner: 2 and 0.25).
The optimal assignment comes from SciPy's ``linear_sum_assignment``.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment


def focal_cost(logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0,
               eps: float = 1e-12) -> torch.Tensor:
    """Focal classification cost [Q, M] of logits [Q, C] for labels [M] (positive minus negative focal term)."""
    p = logits.sigmoid()
    neg = -(1 - p + eps).log() * (1 - alpha) * p.pow(gamma)
    pos = -(p + eps).log() * alpha * (1 - p).pow(gamma)
    return (pos - neg)[:, labels]


class HungarianAssigner:
    """Minimum-cost one-to-one matching of Q queries to M boxes (min(Q, M) pairs).

    Args:
        cls_weight: weight of the focal classification cost.
        reg_weight: weight of the L1 regression cost.
        code_weights: per code entry (10) weights applied to both codes before the L1 distance.
        reg_dims: code entries entering the L1 cost (8: all but the velocity).
        alpha, gamma: focal cost parameters.
    """

    def __init__(self, cls_weight: float = 2.0, reg_weight: float = 0.25,
                 code_weights: Sequence[float] = (2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2),
                 reg_dims: int = 8, alpha: float = 0.25, gamma: float = 2.0):
        if cls_weight < 0 or reg_weight < 0:
            raise ValueError(f"assigner: cls_weight={cls_weight}, reg_weight={reg_weight}: expected >= 0")
        if not 1 <= reg_dims <= len(code_weights):
            raise ValueError(f"assigner.reg_dims={reg_dims}: expected 1..{len(code_weights)}")
        self.cls_weight, self.reg_weight = float(cls_weight), float(reg_weight)
        self.code_weights = [float(w) for w in code_weights]
        self.reg_dims = int(reg_dims)
        self.alpha, self.gamma = float(alpha), float(gamma)

    @torch.no_grad()
    def cost(self, logits: torch.Tensor, codes: torch.Tensor, gt_codes: torch.Tensor, gt_labels: torch.Tensor
             ) -> torch.Tensor:
        """Cost matrix [Q, M] of queries (logits [Q, C], codes [Q, 10]) against boxes (codes [M, 10], labels [M])."""
        w = codes.new_tensor(self.code_weights)[: self.reg_dims]
        reg = torch.cdist((codes[:, : self.reg_dims] * w).float(), (gt_codes[:, : self.reg_dims] * w).float(), p=1)
        cls = focal_cost(logits.float(), gt_labels, self.alpha, self.gamma)
        return self.cls_weight * cls + self.reg_weight * reg

    @torch.no_grad()
    def __call__(self, logits: torch.Tensor, codes: torch.Tensor, gt_codes: torch.Tensor, gt_labels: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """(query indices [K], box indices [K]) long, K = min(Q, M), of the minimum-cost matching."""
        if gt_codes.shape[0] == 0 or codes.shape[0] == 0:
            empty = torch.zeros(0, dtype=torch.long, device=codes.device)
            return empty, empty
        cost = self.cost(logits, codes, gt_codes, gt_labels)
        cost = torch.nan_to_num(cost, nan=1e8, posinf=1e8, neginf=-1e8).cpu().numpy().astype(np.float64)
        rows, cols = linear_sum_assignment(cost)
        dev = codes.device
        return torch.as_tensor(rows, dtype=torch.long, device=dev), torch.as_tensor(cols, dtype=torch.long, device=dev)
