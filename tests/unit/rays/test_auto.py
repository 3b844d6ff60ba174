import torch

from tests.unit.rays.scene import gen, make_batch
from unipad.geometry import VolumeGrid
from unipad.rays.auto import CameraOrLidarRays
from unipad.rays.camera import DepthAwareRays
from unipad.rays.lidar_origin import LidarOriginRays
from unipad.types import SensorBatch


def test_camera_or_lidar_rays_picks_by_calibration_and_logs_the_choice(caplog):
    grid = VolumeGrid([-16, -16, -3, 16, 16, 3], [2, 2, 1.5])
    auto = CameraOrLidarRays(DepthAwareRays(rays_per_view=20, grid=grid), LidarOriginRays(grid, rays_per_frame=30))
    batch = make_batch()
    with caplog.at_level("INFO", logger="unipad"):
        cam = auto(batch, gen())
        auto(batch, gen())
    assert cam.shape == (1, 40)  # 2 cameras x 20 rays, from the camera centres
    assert torch.allclose(cam.origins[0, 0], torch.tensor([0.0, 0.0, 0.5]))
    assert [r.getMessage() for r in caplog.records].count(
        "ray sampler: camera rays through projected LiDAR points (DepthAwareRays, 2 cameras)") == 1
    lidar_only = SensorBatch(points=batch.points, points_batch=batch.points_batch, meta=[{}])
    with caplog.at_level("INFO", logger="unipad"):
        lid = auto(lidar_only, gen())
    assert lid.shape == (1, 30) and torch.equal(lid.origins, torch.zeros(1, 30, 3))
    assert "ray sampler: rays from the LiDAR origin (the data has no camera calibration)" in caplog.text
