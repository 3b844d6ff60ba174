"""Shared by the renderer tests: a pure render function called from flat keyword arguments, module inputs."""
import math
from dataclasses import fields

import torch

from unipad.geometry import VolumeGrid
from unipad.renderers.base import RenderQuery
from unipad.types import RayBundle, VoxelVolume

QUERY_KEYS = {f.name for f in fields(RenderQuery)}


def render(render_fn, field_fn, grid, origins, directions, *args, **kw):
    """render_fn(RenderQuery(field_fn, grid, origins, directions, <query keys of kw>), *args, <other kw>)."""
    query = RenderQuery(field_fn, grid, origins, directions, **{k: v for k, v in kw.items() if k in QUERY_KEYS})
    return render_fn(query, *args, **{k: v for k, v in kw.items() if k not in QUERY_KEYS})


def module_inputs(dtype=torch.float64, c=4, r=10, padding=True):
    """A random [2, c] volume over +-8 m and r rays per frame from the origin, slightly downwards, with
    random colours; ``padding``: the last two rays of frame 1 are not valid."""
    grid = VolumeGrid([-8.0, -8.0, -2.0, 8.0, 8.0, 2.0], [1.0, 1.0, 1.0])
    g = torch.Generator().manual_seed(0)
    feat = torch.randn(2, c, *grid.shape_zyx, dtype=dtype, generator=g)
    az = torch.rand(2, r, generator=g, dtype=dtype) * 2 * math.pi
    d = torch.stack([az.cos(), az.sin(), torch.full_like(az, -0.1)], -1)
    d = d / d.norm(dim=-1, keepdim=True)
    o = torch.zeros(2, r, 3, dtype=dtype)
    ones = torch.ones(2, r, dtype=torch.bool)
    valid = ones.clone()
    if padding:
        valid[1, -2:] = False
    rgb = torch.rand(2, r, 3, generator=g, dtype=dtype)
    return VoxelVolume(feat, grid), RayBundle(o, d, torch.full((2, r), 5.0, dtype=dtype), ones, valid, rgb=rgb)
