"""Center-based box coding on the BEV grid (CenterPoint-style regression targets).

A box is represented by the BEV cell that holds its centre plus a 10-vector

    [dx, dy, z, log l, log w, log h, sin yaw, cos yaw, vx, vy]

with (dx, dy) in [0, 1) the centre's offset inside the cell (in cells), z the centre height
(metres, LiDAR frame), sizes in log-metres, and the velocity in m/s (LiDAR frame axes).
"""
from __future__ import annotations

import torch

from unipad.geometry import VolumeGrid

CODE_SIZE = 10
CODE_NAMES: tuple[str, ...] = ("dx", "dy", "z", "log_l", "log_w", "log_h", "sin", "cos", "vx", "vy")


class CenterBoxCoder:
    """Encodes boxes to (cell, 10-vector) targets on a BEV grid and decodes them back.

    The BEV grid is the (x, y) plane of ``grid`` with cells ``out_size_factor`` times its
    voxels (a BEV neck with stride > 1 coarsens the map). Cell (iy, ix) spans
    x in [x0 + ix * sx, x0 + (ix + 1) * sx), with sx = dx * out_size_factor (likewise y);
    feature maps are indexed [..., Y, X] and flat cell indices are iy * X + ix.

    Args:
        grid: the unified volume grid (its x/y range and voxel size).
        out_size_factor: BEV cell size in unified voxels (>= 1).
        min_size: sizes are clamped to at least this many metres before the log.
    """

    def __init__(self, grid: VolumeGrid, out_size_factor: int = 1, min_size: float = 1e-3):
        if isinstance(out_size_factor, bool) or int(out_size_factor) != out_size_factor or out_size_factor < 1:
            raise ValueError(f"coder.out_size_factor={out_size_factor}: expected an integer >= 1")
        if min_size <= 0:
            raise ValueError(f"coder.min_size={min_size}: expected a positive size in metres")
        self.grid = grid
        self.out_size_factor = int(out_size_factor)
        self.min_size = float(min_size)
        nx, ny, _ = grid.shape_xyz
        f = self.out_size_factor
        if nx % f or ny % f:
            raise ValueError(f"coder.out_size_factor={f}: does not divide the BEV grid {nx} x {ny}")
        self.shape_yx: tuple[int, int] = (ny // f, nx // f)
        self.cell_size: tuple[float, float] = (grid.voxel_size[0] * f, grid.voxel_size[1] * f)
        self.origin: tuple[float, float] = (grid.pc_range[0], grid.pc_range[1])

    # ----- cells ---------------------------------------------------------------------------------
    def to_cells(self, xy: torch.Tensor) -> torch.Tensor:
        """Metric (x, y) [..., 2] -> continuous cell coordinates (cx, cy) [..., 2] (cell i spans [i, i+1))."""
        origin = xy.new_tensor(self.origin)
        size = xy.new_tensor(self.cell_size)
        return (xy - origin) / size

    def from_cells(self, cxy: torch.Tensor) -> torch.Tensor:
        """Continuous cell coordinates [..., 2] -> metric (x, y) [..., 2]."""
        return cxy * cxy.new_tensor(self.cell_size) + cxy.new_tensor(self.origin)

    def cell_centres(self, dtype=torch.float32, device=None) -> torch.Tensor:
        """Metric (x, y) of every BEV cell centre, [Y, X, 2]."""
        Y, X = self.shape_yx
        iy, ix = torch.meshgrid(torch.arange(Y, dtype=dtype, device=device), torch.arange(X, dtype=dtype, device=device),
                                indexing="ij")
        return self.from_cells(torch.stack([ix, iy], -1) + 0.5)

    # ----- coding --------------------------------------------------------------------------------
    def encode(self, boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Boxes [M, 9] -> (cells [M, 2] long (ix, iy), inside [M] bool, targets [M, 10]).

        ``inside`` is False for boxes whose centre falls outside the BEV grid (their cells are
        clamped into range and must be ignored).
        """
        if boxes.ndim != 2 or boxes.shape[1] < 9:
            raise ValueError(f"boxes: expected [M, 9] (x, y, z, l, w, h, yaw, vx, vy), got {list(boxes.shape)}")
        c = self.to_cells(boxes[:, :2])
        cell = torch.floor(c)
        Y, X = self.shape_yx
        inside = (cell[:, 0] >= 0) & (cell[:, 0] < X) & (cell[:, 1] >= 0) & (cell[:, 1] < Y)
        sizes = boxes[:, 3:6].clamp_min(self.min_size).log()
        yaw = boxes[:, 6:7]
        targets = torch.cat([c - cell, boxes[:, 2:3], sizes, yaw.sin(), yaw.cos(), boxes[:, 7:9]], dim=1)
        cells = torch.stack([cell[:, 0].clamp(0, X - 1), cell[:, 1].clamp(0, Y - 1)], -1).long()
        return cells, inside, targets

    def decode(self, cells: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """(cells [..., 2] (ix, iy), codes [..., 10]) -> boxes [..., 9] (yaw in (-pi, pi])."""
        if codes.shape[-1] != CODE_SIZE:
            raise ValueError(f"codes: expected last dimension {CODE_SIZE} ({', '.join(CODE_NAMES)}), got {codes.shape[-1]}")
        xy = self.from_cells(cells.to(codes.dtype) + codes[..., 0:2])
        sizes = codes[..., 3:6].exp()
        yaw = torch.atan2(codes[..., 6:7], codes[..., 7:8])
        return torch.cat([xy, codes[..., 2:3], sizes, yaw, codes[..., 8:10]], dim=-1)

    def flat_index(self, cells: torch.Tensor) -> torch.Tensor:
        """(ix, iy) [..., 2] long -> flat cell index iy * X + ix [...]."""
        return cells[..., 1] * self.shape_yx[1] + cells[..., 0]

    def unflatten(self, index: torch.Tensor) -> torch.Tensor:
        """Flat cell index [...] -> (ix, iy) [..., 2] long."""
        X = self.shape_yx[1]
        return torch.stack([index % X, torch.div(index, X, rounding_mode="floor")], -1)


def box_corners_bev(boxes: torch.Tensor) -> torch.Tensor:
    """BEV footprint corners [..., 4, 2] (counter-clockwise) of boxes [..., >=7]."""
    cx, cy, l, w, yaw = boxes[..., 0], boxes[..., 1], boxes[..., 3], boxes[..., 4], boxes[..., 6]
    c, s = yaw.cos(), yaw.sin()
    sx = boxes.new_tensor([0.5, -0.5, -0.5, 0.5])
    sy = boxes.new_tensor([0.5, 0.5, -0.5, -0.5])
    lx = l[..., None] * sx  # local corners, CCW: (+,+), (-,+), (-,-), (+,-)
    ly = w[..., None] * sy
    x = cx[..., None] + c[..., None] * lx - s[..., None] * ly
    y = cy[..., None] + s[..., None] * lx + c[..., None] * ly
    return torch.stack([x, y], -1)



def centre_range(value, key: str = "head.post_center_range") -> list[float] | None:
    """A (x0, y0, z0, x1, y1, z1) range in metres as floats, or None; a one-line ValueError naming ``key``."""
    if value is None:
        return None
    if len(value) != 6:
        raise ValueError(f"{key}: expected 6 numbers (x0, y0, z0, x1, y1, z1) or null")
    return [float(v) for v in value]


def centres_inside(boxes: torch.Tensor, box_range: list[float]) -> torch.Tensor:
    """[...] bool: box centres of boxes [..., >=3] inside the closed range (x0, y0, z0, x1, y1, z1)."""
    lo, hi = boxes.new_tensor(box_range[:3]), boxes.new_tensor(box_range[3:])
    return ((boxes[..., :3] >= lo) & (boxes[..., :3] <= hi)).all(-1)
