"""CBGS class-balanced sampling (mmdet3d CBGSDataset rule) and its data-module switch ``data.cbgs``."""
from __future__ import annotations

import numpy as np
import pytest
from torch.utils.data import Dataset, Subset

from unipad.data.datamodule import SensorDataModule
from unipad.data.samplers import CBGSDataset, cbgs_indices, frame_box_labels


def test_cbgs_counts_known_answer():
    # class 0 in frames 0..3, class 1 in frame 3 only: D = 5 listings, each of the K = 2 classes present gets
    # int(n_c * 0.5 / (n_c / 5)) frames (class 2 occurs nowhere)
    frames = [[0], [0, 0], [0], [0, 1], []]
    idx = cbgs_indices(frames, num_classes=3, seed=0)
    assert len(idx) == 2 + 2  # int(4 * 0.625) + int(1 * 2.5)
    assert idx[2:] == [3, 3] and set(idx[:2]) <= {0, 1, 2, 3}
    assert cbgs_indices(frames, 3, seed=0) == idx  # seeded
    with pytest.raises(ValueError, match="no training frame has a box"):
        cbgs_indices([[], []], 2)
    with pytest.raises(ValueError, match="frame 1 has box label 7"):
        cbgs_indices([[0], [7]], 2)


def test_cbgs_balances_the_class_shares():
    rng = np.random.default_rng(0)
    # class 0 in every frame, class 1 in about 20 %, class 2 in 2 %
    frames = [[0] + ([1] if rng.random() < 0.2 else []) + ([2] if i % 50 == 0 else []) for i in range(1000)]
    idx = cbgs_indices(frames, num_classes=10, seed=1)
    listed = sum(len(set(f)) for f in frames)
    assert listed - 3 <= len(idx) <= listed  # 3 classes x int(D / 3) frames
    draws = np.array_split(np.asarray(idx), np.cumsum([int(listed / 3)] * 2))  # class by class
    for c, part in enumerate(draws):
        assert len(part) == int(listed / 3) and all(c in frames[i] for i in part)
    share = np.mean([2 in frames[i] for i in idx])
    assert 0.3 < share < 0.4  # the rare class went from 2 % of the frames to about a third


class Labelled(Dataset):
    def __init__(self, labels):
        self.labels = labels

    def __len__(self):
        return len(self.labels)

    def __getitem__(self, item):
        return {"box_labels": np.asarray(self.labels[item if isinstance(item, int) else item[0]]), "item": item}


def test_wrapper_maps_items_and_reads_nuscenes_valid_flags():
    ds = Labelled([[0], [0], [0], [0, 1], []])
    w = CBGSDataset(ds, num_classes=2, seed=0)
    assert len(w) == 4 and w[3]["item"] == 3 and w[(3, 5)]["item"] == (3, 5)  # (index, epoch) passes through
    assert frame_box_labels(Subset(ds, [3, 4]), 0).tolist() == [0, 1]

    class Records:  # nuScenes: labels of the boxes with LiDAR or radar points, no frame loaded
        def __init__(self):
            self.records = [{"box_labels": np.array([0, 1, 2]), "num_lidar_pts": np.array([0, 3, 0]),
                             "num_radar_pts": np.array([0, 0, 1])}]

    assert frame_box_labels(Records(), 0).tolist() == [1, 2]


class Tiny(SensorDataModule):
    def __init__(self, dataset, batch_size: int = 1):
        super().__init__()
        self.dataset, self.batch_size, self.num_workers = dataset, batch_size, 0


def test_data_cbgs_switches_the_train_loader_to_the_balanced_frames():
    ds = Labelled([[0], [0], [0], [0, 1], []])
    assert Tiny(ds).cbgs is False and len(Tiny(ds).make_loader(ds, train=True).dataset) == 5
    on = Tiny(ds, cbgs=True)
    loader = on.make_loader(ds, train=True, seed=3)
    assert isinstance(loader.dataset, CBGSDataset) and len(loader.dataset) == 4  # 2 classes present: 2 + 2
    assert on.make_loader(ds, train=False).dataset is ds  # evaluation sees every frame once
    with pytest.raises(ValueError, match=r"data.cbgs='yes': expected true or false"):
        Tiny(ds, cbgs="yes")
