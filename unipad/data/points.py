"""The LiDAR point layout shared by every data source.

``points`` is float32 [P, 6], one row per return, columns ``POINT_COLUMNS``:

    x, y, z     metres, LiDAR frame of the keyframe (earlier sweeps are motion-compensated into it)
    intensity   0..255
    time_lag    seconds, keyframe time - sweep time (0 for the keyframe's own points, > 0 for sweeps)
    ring        beam index of the return

Rows hold the keyframe's points first (in the order the sensor / the ``.pcd.bin`` gives them),
then each earlier sweep, newest first. An encoder with F input channels reads the first F
columns: F = 4 is x, y, z, intensity; F = 5 adds the time lag (the official multi-sweep input,
whose loader writes the time lag over the ring column of nuScenes' files).
"""
from __future__ import annotations

from typing import Any

POINT_COLUMNS: tuple[str, ...] = ("x", "y", "z", "intensity", "time_lag", "ring")
NUM_POINT_COLUMNS = len(POINT_COLUMNS)
INTENSITY = POINT_COLUMNS.index("intensity")
TIME_LAG = POINT_COLUMNS.index("time_lag")
RING = POINT_COLUMNS.index("ring")


def keyframe_mask(points: Any) -> Any:
    """[P] bool (numpy or torch, like ``points``): the rows that are keyframe points (time lag 0)."""
    if points.ndim != 2 or points.shape[1] <= TIME_LAG:
        raise ValueError(f"points: expected [P, {NUM_POINT_COLUMNS}] ({', '.join(POINT_COLUMNS)}), "
                         f"got {list(points.shape)}")
    return points[:, TIME_LAG] == 0


__all__ = ["POINT_COLUMNS", "NUM_POINT_COLUMNS", "INTENSITY", "TIME_LAG", "RING", "keyframe_mask"]
