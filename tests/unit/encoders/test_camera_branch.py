"""The camera branch's input contract: a batch without images is refused naming the keys to set."""
import pytest
import torch

from unipad.encoders.camera_branch import CameraBranch
from unipad.geometry import VolumeGrid
from unipad.types import SensorBatch


def test_a_batch_without_images_names_data_load_images():
    grid = VolumeGrid([-1.0, -1.0, -1.0, 1.0, 1.0, 1.0], [2.0, 2.0, 2.0])
    branch = CameraBranch(grid, torch.nn.Identity(), torch.nn.Identity(), torch.nn.Identity())
    batch = SensorBatch(points=torch.zeros(0, 6), points_batch=torch.zeros(0, dtype=torch.long), images=None,
                        lidar2img=torch.eye(4).expand(1, 2, 4, 4), image_size=(30, 40))
    with pytest.raises(ValueError, match=r"modality=camera or fusion\) needs images .* expected data.load_images=true"
                                         r" .*got images=None, lidar2img=set"):
        branch(batch, torch.Generator().manual_seed(0))
