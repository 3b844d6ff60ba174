"""The rays' [near, far] interval in the volume box."""
import torch

from unipad.geometry import VolumeGrid
from unipad.renderers.sampling.interval import ray_interval

D = torch.float64
GRID = VolumeGrid([-10.0, -10.0, -2.0, 10.0, 10.0, 2.0], [1.0, 1.0, 1.0])


def test_ray_interval_near_far_and_misses():
    o = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-20.0, 0.0, 0.0], [0.0, 0.0, 5.0], [9.5, 0.0, 0.0]], dtype=D)
    d = torch.tensor([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]], dtype=D)
    t0, t1, hit = ray_interval(GRID, o, d, near=1.0)
    torch.testing.assert_close(t0[:3], torch.tensor([1.0, 1.0, 10.0], dtype=D))
    torch.testing.assert_close(t1[:3], torch.tensor([10.0, 2.0, 30.0], dtype=D))
    # above the box: miss; starts inside but leaves before near: miss (dummy interval of 1 m)
    assert hit.tolist() == [True, True, True, False, False]
    assert torch.all(t1 > t0)
