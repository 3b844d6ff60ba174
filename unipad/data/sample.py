"""A data set's sample dict, numpy -> torch (what every data source's ``__getitem__`` returns).

Numeric arrays become tensors: images uint8 [N, 3, H, W] -> float32 in [0, 1]; camera matrices,
boxes, points and depth maps -> float32; every other array keeps its dtype (poses stay float64,
labels int64). Non-array values (str, tuples, lists) pass through.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

FLOAT32_KEYS = ("intrinsics", "cam2lidar", "lidar2img", "boxes", "points", "depth_maps")


def to_torch(sample: dict[str, Any]) -> dict[str, Any]:
    """The sample with its numeric numpy arrays as tensors (see the module docstring)."""
    out: dict[str, Any] = {}
    for k, v in sample.items():
        if isinstance(v, np.ndarray) and v.dtype.kind in "biuf":
            if k == "images":
                t = torch.from_numpy(np.ascontiguousarray(v))
                t = t.float().div_(255.0) if v.dtype == np.uint8 else t.float()
            elif k in FLOAT32_KEYS:
                t = torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32))
            else:
                t = torch.from_numpy(np.ascontiguousarray(v))
            out[k] = t
        else:
            out[k] = v
    return out


__all__ = ["to_torch", "FLOAT32_KEYS"]
