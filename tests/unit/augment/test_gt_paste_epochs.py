"""GT-paste off in the last N epochs (the official final fine-tunes' "comment this for the last 5 epoch"): the epoch
of every item reaches the transform in the loader's (persistent) workers, and a resumed run switches in the same
epoch as an uninterrupted one."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.unit.data.fake_frames import FakeFrames
from unipad.augment.gt_database import ObjectPaste
from unipad.data.classes import DETECTION_CLASSES
from unipad.data.datamodule import EpochSteps, SensorDataModule
from unipad.data.sample import to_torch
from unipad.data.transforms import Compose

CAR = DETECTION_CLASSES.index("car")


def _cloud(centre, n=6, seed=0):
    rng = np.random.default_rng(seed)
    xyz = np.asarray(centre) + rng.uniform(-0.3, 0.3, (n, 3))
    return np.c_[xyz, np.full(n, 9.0), np.zeros(n), np.zeros(n)].astype(np.float32)


class Frames(FakeFrames, torch.utils.data.Dataset):
    """nuScenes-like: items (index, epoch), transform with ``default_rng([0, epoch, index])``; frame i holds a car
    at (10 i, 0) and nothing else, so a paste adds the other frames' cars."""

    def __init__(self, n=4):
        super().__init__([{"points": np.concatenate([_cloud((10.0 * i, 0, 0), seed=i), _cloud((0, -30, 0), 2)]),
                                    "boxes": np.array([[10.0 * i, 0, 0, 4, 2, 1.5, 0, 0, 0]]),
                                    "box_labels": np.array([CAR])} for i in range(n)], tag="epochs")

    def __getitem__(self, item):
        i, epoch = item
        return to_torch(self.transform(self.load_frame(i), np.random.default_rng([0, epoch, i])))


class Module(SensorDataModule):
    def __init__(self, num_workers=0):
        super().__init__()
        self.batch_size, self.num_workers = 1, num_workers


def _loader(tmp_path, num_workers=0, stop=5, max_epochs=20):
    ds = Frames()
    ds.transform = Compose([ObjectPaste({"car": 5}, cache_dir=str(tmp_path), min_points=1,
                                        stop_epochs_before_end=stop, max_epochs=max_epochs)])
    return Module(num_workers).make_loader(ds, train=True, seed=0, with_epoch=True)


def _epoch(loader, epoch):
    loader.sampler.set_epoch(epoch)  # Lightning's call at every epoch start
    return [(len(b.boxes[0]), b.points.numpy().copy()) for b in loader]


def test_paste_stops_for_the_last_epochs_in_persistent_workers(tmp_path):
    loader = _loader(tmp_path, num_workers=1)
    assert loader.persistent_workers and isinstance(loader.dataset, EpochSteps)
    on, off = _epoch(loader, 14), _epoch(loader, 15)  # the same worker process serves both epochs
    assert [n for n, _ in on] == [4] * 4  # each frame: its car + the 3 others (its own collides)
    assert [n for n, _ in off] == [1] * 4  # epochs 15..19 of 20: no paste
    assert [n for n, _ in _epoch(loader, 0)] == [4] * 4


def test_a_resumed_run_pastes_as_an_uninterrupted_one(tmp_path):
    straight = _loader(tmp_path)
    full = _epoch(straight, 14) + _epoch(straight, 15)
    resumed = _loader(tmp_path)  # a new process: its loader restores the checkpoint's position (epoch 14, 1 batch)
    resumed.load_state_dict({**straight.state_dict(), "epoch": 14, "batches": 1})
    rest = [(len(b.boxes[0]), b.points.numpy().copy()) for b in resumed] + _epoch(resumed, 15)
    assert len(rest) == len(full) - 1
    for (n_a, p_a), (n_b, p_b) in zip(full[1:], rest):
        assert n_a == n_b
        np.testing.assert_array_equal(p_a, p_b)
    ended = _loader(tmp_path)  # a checkpoint at the end of epoch 14 continues with epoch 15: no paste
    ended.load_state_dict({**straight.state_dict(), "epoch": 14, "batches": len(ended)})
    assert [len(b.boxes[0]) for b in ended] == [1] * 4


def test_the_last_epochs_need_an_epoch_budget_and_the_items_epoch(tmp_path):
    with pytest.raises(ValueError, match=r"^ObjectPaste: stop_epochs_before_end=5 needs an epoch budget, got "
                                         r"max_epochs=-1 \(trainer.max_epochs; a step budget"):
        ObjectPaste(cache_dir=str(tmp_path), stop_epochs_before_end=5, max_epochs=-1)
    paste = ObjectPaste(cache_dir=str(tmp_path), stop_epochs_before_end=5, max_epochs=20)
    with pytest.raises(ValueError, match=r"^ObjectPaste: stop_epochs_before_end=5 needs each item's epoch"):
        paste({"points": _cloud((0, 0, 0))}, np.random.default_rng(0))
    paste.set_epoch(15)
    sample = {"points": _cloud((0, 0, 0))}
    assert paste(sample, np.random.default_rng(0))["points"] is sample["points"]  # off: no database needed
    assert ObjectPaste(cache_dir=str(tmp_path)).pastes()  # default: every epoch, no epoch needed
