"""The fine-tunes' picture callbacks: when they draw, what frame they keep, which files they write."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from unipad.callbacks.pictures import DetectionPicture, SegmentationPicture, picture_due

from unipad.heads.base import Detections
from unipad.types import SensorBatch


def _trainer(tmp_path, epoch=0, max_epochs=4, sanity=False, rank0=True, step=7):
    return SimpleNamespace(sanity_checking=sanity, is_global_zero=rank0, current_epoch=epoch, max_epochs=max_epochs,
                           global_step=step, default_root_dir=str(tmp_path), loggers=[])


@pytest.mark.parametrize(("every", "epoch", "kw", "due"), [
    (2, 0, {}, True), (2, 1, {}, False), (2, 2, {}, True),
    (2, 3, {}, True),  # the last epoch always draws
    (0, 0, {}, False),  # 0 = never
    (1, 0, {"sanity": True}, False), (1, 0, {"rank0": False}, False),
    (2, 5, {"max_epochs": None}, False),
])
def test_picture_due(tmp_path, every, epoch, kw, due):
    assert picture_due(_trainer(tmp_path, epoch, **kw), every) is due


def _batch():
    points = torch.tensor([[1.0, 2.0, 0.0, 0.5], [3.0, -1.0, 0.0, 0.5], [9.0, 9.0, 0.0, 0.5]])
    return SensorBatch(points, torch.tensor([0, 0, 1]), point_labels=torch.tensor([0, 4, 7]))


def test_detection_picture_keeps_frame_0_of_the_first_batch_and_writes_the_bev(tmp_path):
    cb = DetectionPicture(every_n_epochs=1, score_threshold=0.5)
    trainer = _trainer(tmp_path, epoch=1, step=12)
    task = SimpleNamespace(grid=SimpleNamespace(pc_range=(-10, -10, -5, 10, 10, 3)))
    box = torch.tensor([[1.0, 2.0, -1.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]])
    out = {"detections": [Detections(box, torch.tensor([0.9]), torch.tensor([0]))], "boxes": [box],
           "labels": [torch.tensor([0])]}
    cb.on_validation_epoch_start(trainer, task)
    cb.on_validation_batch_end(trainer, task, out, _batch(), 0)
    cb.on_validation_batch_end(trainer, task, {"detections": [], "boxes": [], "labels": []}, _batch(), 1)  # kept: 0
    np.testing.assert_array_equal(cb._frame["points"], [[1.0, 2.0, 0.0], [3.0, -1.0, 0.0]])  # frame 0 only
    cb.on_validation_epoch_end(trainer, task)
    assert cb.written == [tmp_path / "detection" / "bev_epoch001_step000012.png"] and cb.written[0].is_file()
    cb.on_validation_epoch_start(trainer, task)
    cb.on_validation_epoch_end(trainer, task)  # nothing kept this epoch: nothing drawn
    assert len(cb.written) == 1


def test_segmentation_picture_draws_labels_and_skips_the_sanity_check(tmp_path):
    cb = SegmentationPicture(every_n_epochs=1)
    task = SimpleNamespace(input_grid=SimpleNamespace(pc_range=(-10, -10, -5, 10, 10, 3)))
    sanity = _trainer(tmp_path, sanity=True)
    cb.on_validation_epoch_start(sanity, task)
    cb.on_validation_batch_end(sanity, task, {"pred": torch.tensor([2, 3, 5])}, _batch(), 0)
    cb.on_validation_epoch_end(sanity, task)
    assert cb.written == []
    trainer = _trainer(tmp_path, epoch=0, step=3)
    cb.on_validation_epoch_start(trainer, task)
    cb.on_validation_batch_end(trainer, task, {"pred": torch.tensor([2, 3, 5])}, _batch(), 0)
    np.testing.assert_array_equal(cb._frame["pred"], [3, 4])  # class index + 1 = lidarseg label, frame 0
    np.testing.assert_array_equal(cb._frame["gt"], [0, 4])
    cb.on_validation_epoch_end(trainer, task)
    assert cb.written == [tmp_path / "segmentation" / "seg_epoch000_step000003.png"] and cb.written[0].is_file()
    with pytest.raises(ValueError, match="every_n_epochs=-1"):
        SegmentationPicture(every_n_epochs=-1)
