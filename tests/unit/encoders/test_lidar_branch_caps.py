"""The LiDAR branch applies the official voxelisation caps: [training, evaluation] voxels per frame."""
import pytest
import torch

from unipad.encoders.lidar_branch import LidarBranch
from unipad.geometry import VolumeGrid


class _Count(torch.nn.Module):  # stands in for the sparse encoder: records the voxels it is given
    out_channels = 1

    def forward(self, voxels):
        self.seen = voxels
        raise StopIteration


def _branch(**caps):
    grid = VolumeGrid([0, 0, 0, 4, 4, 4], [1, 1, 1])
    return LidarBranch(grid, _Count(), [1, 1, 1], point_features=3, **caps)


def test_voxel_caps_differ_between_training_and_evaluation():
    from types import SimpleNamespace

    pts = torch.tensor([[0.5, 0.5, 0.5], [0.6, 0.5, 0.5], [0.7, 0.5, 0.5], [1.5, 0.5, 0.5], [2.5, 0.5, 0.5]])
    batch = SimpleNamespace(points=pts, points_batch=torch.zeros(5, dtype=torch.long), batch_size=1)
    branch = _branch(max_points_per_voxel=2, max_voxels=[2, 3])
    for training, voxels, first_mean in ((True, 2, 0.55), (False, 3, 0.55)):
        branch.train(training)
        with pytest.raises(StopIteration):
            branch(batch)
        v = branch.encoder.seen
        assert len(v.coords) == voxels
        assert v.features[0, 0].item() == pytest.approx(first_mean)  # the first two points of the first voxel
    with pytest.raises(ValueError, match=r"^max_voxels=\[1\]: expected \[training, evaluation\] caps"):
        _branch(max_voxels=[1])
