"""Box code of the query (DETR-style) head: a 10-vector per box, no grid cell.

    [cx, cy, log l, log w, cz, log h, sin yaw, cos yaw, vx, vy]

Centres and velocities in metres and m/s (LiDAR frame), sizes in log-metres; the layout of the
official UVTR head (centre x, y first, centre z fifth), with our (l, w) size order. The head predicts
the centre as a sigmoid over the volume's range (``to_unit`` / ``from_unit``); the L1 loss and the
matching cost compare codes with weights [2, 2, 1, 1, 1, 1, 1, 1, 0.2, 0.2] (official).
"""
from __future__ import annotations

import torch

QUERY_CODE_SIZE = 10
QUERY_CODE_NAMES: tuple[str, ...] = ("cx", "cy", "log_l", "log_w", "cz", "log_h", "sin", "cos", "vx", "vy")
CENTRE_DIMS = (0, 1, 4)  # code positions of x, y, z


class QueryBoxCoder:
    """Boxes [..., 9] (x, y, z, l, w, h, yaw, vx, vy) <-> codes [..., 10]; unit-cube centres over ``pc_range``.

    Args:
        pc_range: (x0, y0, z0, x1, y1, z1) in metres: the volume the reference points live in.
        min_size: sizes are clamped to at least this many metres before the log.
    """

    def __init__(self, pc_range, min_size: float = 1e-3):
        r = [float(v) for v in pc_range]
        if len(r) != 6 or not all(r[i + 3] > r[i] for i in range(3)):
            raise ValueError(f"coder.pc_range={list(pc_range)}: expected (x0, y0, z0, x1, y1, z1) with x1>x0, y1>y0, z1>z0")
        if min_size <= 0:
            raise ValueError(f"coder.min_size={min_size}: expected a positive size in metres")
        self.pc_range = r
        self.min_size = float(min_size)

    def encode(self, boxes: torch.Tensor) -> torch.Tensor:
        """Boxes [..., 9] -> codes [..., 10]."""
        if boxes.shape[-1] < 9:
            raise ValueError(f"boxes: expected [..., 9] (x, y, z, l, w, h, yaw, vx, vy), got {list(boxes.shape)}")
        logs = boxes[..., 3:6].clamp_min(self.min_size).log()
        yaw = boxes[..., 6:7]
        return torch.cat([boxes[..., 0:2], logs[..., 0:2], boxes[..., 2:3], logs[..., 2:3], yaw.sin(), yaw.cos(),
                          boxes[..., 7:9]], dim=-1)

    def decode(self, codes: torch.Tensor) -> torch.Tensor:
        """Codes [..., 10] -> boxes [..., 9] (yaw in (-pi, pi])."""
        if codes.shape[-1] != QUERY_CODE_SIZE:
            raise ValueError(f"codes: expected last dimension {QUERY_CODE_SIZE} ({', '.join(QUERY_CODE_NAMES)}), "
                             f"got {codes.shape[-1]}")
        sizes = torch.cat([codes[..., 2:4], codes[..., 5:6]], dim=-1).exp()
        yaw = torch.atan2(codes[..., 6:7], codes[..., 7:8])
        return torch.cat([codes[..., 0:2], codes[..., 4:5], sizes, yaw, codes[..., 8:10]], dim=-1)

    def to_unit(self, xyz: torch.Tensor) -> torch.Tensor:
        """Metric centres [..., 3] -> [0, 1]^3 over ``pc_range`` (not clamped)."""
        lo = xyz.new_tensor(self.pc_range[:3])
        hi = xyz.new_tensor(self.pc_range[3:])
        return (xyz - lo) / (hi - lo)

    def from_unit(self, unit: torch.Tensor) -> torch.Tensor:
        """[0, 1]^3 [..., 3] -> metric centres [..., 3]."""
        lo = unit.new_tensor(self.pc_range[:3])
        hi = unit.new_tensor(self.pc_range[3:])
        return lo + unit * (hi - lo)
