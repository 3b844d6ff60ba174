"""A shuffling train loader whose position goes into Lightning checkpoints (exact mid-epoch resume).

Lightning 2.6 does not fast-forward an ordinary map-style ``DataLoader`` when a run resumes from
a checkpoint written mid-epoch: it warns ("your dataloader is not resumable") and starts a fresh
iterator, so the resumed epoch sees the first batches again, and a ``RandomSampler`` draws a new
order from the global RNG. It does save and restore the ``state_dict`` of every train loader that
has ``state_dict`` / ``load_state_dict`` (``fit_loop`` -> ``combined_loader`` in the checkpoint),
and it restores that state before it creates the iterator. :class:`ResumableDataLoader` uses this:

* the order of epoch ``e`` is a pure function of ``(seed, e)`` (:class:`EpochShuffleSampler`), not
  of any global RNG state;
* the loader counts the batches it has handed out in the current epoch. Lightning does not
  pre-fetch from loaders with a length, so that count is exactly the number of batches the loop
  consumed when a checkpoint is written (DataLoader workers pre-fetch indices internally, but the
  count is taken on the loader's output, after them);
* on restore the next iterator skips those samples, so the resumed run continues with the batch
  the interrupted one would have taken next.

The sampler is a ``DistributedSampler``, so Lightning does not wrap it under DDP: it shards the
same permutation over ranks itself (rank and world size are read from ``torch.distributed`` when
the first iterator is made, after the process group exists).

:class:`CBGSDataset` is the class-balanced grouping and sampling of the official LiDAR fine-tunes
(mmdet3d ``CBGSDataset``, ``data.cbgs=true``): frames are duplicated so that every class holds about the
same share of the epoch (:func:`cbgs_indices`); the shuffling loader then runs over the longer list.
"""
from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Subset

STATE_VERSION = 1


class EpochShuffleSampler(DistributedSampler):
    """Seeded per-epoch permutation, sharded over ranks, that can start mid-epoch.

    Epoch ``e`` uses ``torch.randperm(n, generator=Generator().manual_seed(f(seed, e)))`` (or
    ``0..n-1`` without shuffling), padded by wrapping around to a multiple of the world size as
    ``DistributedSampler`` does; rank ``r`` takes positions ``r, r + R, r + 2R, ...``.

    Args:
        num_samples_total: length of the dataset (>= 1).
        shuffle: permute each epoch (False: dataset order).
        seed: data-order seed.
        num_replicas: world size (None: ``torch.distributed`` world size when initialised, else 1).
        rank: this process's rank (None: ``torch.distributed`` rank when initialised, else 0).
        with_epoch: yield ``(index, epoch)`` pairs (for datasets whose augmentation is seeded per
            sample and epoch, like the nuScenes reader) instead of plain indices.
    """

    def __init__(
        self,
        num_samples_total: int,
        shuffle: bool = True,
        seed: int = 0,
        num_replicas: int | None = None,
        rank: int | None = None,
        with_epoch: bool = False,
    ) -> None:
        # DistributedSampler.__init__ is not called: it needs an initialised process group, and
        # the loader is built before Lightning has one. The attributes it would set are set here.
        if int(num_samples_total) < 1:
            raise ValueError(f"num_samples_total={num_samples_total}: expected a non-empty dataset")
        if num_replicas is not None and int(num_replicas) < 1:
            raise ValueError(f"num_replicas={num_replicas}: expected >= 1")
        if rank is not None and num_replicas is not None and not 0 <= int(rank) < int(num_replicas):
            raise ValueError(f"rank={rank}: expected 0 <= rank < num_replicas={num_replicas}")
        self.n = int(num_samples_total)
        self.shuffle = bool(shuffle)
        self.seed = int(seed)
        self._num_replicas = None if num_replicas is None else int(num_replicas)
        self._rank = None if rank is None else int(rank)
        self.epoch = 0
        self.drop_last = False
        self._skip = 0  # samples of this rank to skip at the start of the next iterator
        self.with_epoch = bool(with_epoch)

    # DistributedSampler's public attributes, resolved lazily
    @property
    def num_replicas(self) -> int:
        if self._num_replicas is not None:
            return self._num_replicas
        return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1

    @property
    def rank(self) -> int:
        if self._rank is not None:
            return self._rank
        return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0

    @property
    def num_samples(self) -> int:
        """Samples per rank and epoch."""
        return math.ceil(self.n / self.num_replicas)

    @property
    def total_size(self) -> int:
        return self.num_samples * self.num_replicas

    def set_epoch(self, epoch: int) -> None:
        """Lightning calls this at every epoch start; a pending mid-epoch skip belongs to its own epoch only."""
        if int(epoch) != self.epoch:
            self._skip = 0
        self.epoch = int(epoch)

    def skip_next(self, num_samples: int) -> None:
        """Make the next iterator start after ``num_samples`` samples of this rank's epoch order."""
        if not 0 <= int(num_samples) <= self.num_samples:
            raise ValueError(f"skip_next: {num_samples} samples; expected 0..{self.num_samples}")
        self._skip = int(num_samples)

    def epoch_order(self, epoch: int) -> list[int]:
        """All ranks' indices of ``epoch`` before sharding ([total_size])."""
        if self.shuffle:
            g = torch.Generator().manual_seed((self.seed * 1_000_003 + int(epoch) * 7_919 + 17) % (2**63 - 1))
            order = torch.randperm(self.n, generator=g).tolist()
        else:
            order = list(range(self.n))
        pad = self.total_size - self.n
        if pad:
            order += (order * math.ceil(pad / self.n))[:pad]
        return order

    def __iter__(self) -> Iterator[int] | Iterator[tuple[int, int]]:
        mine = self.epoch_order(self.epoch)[self.rank : self.total_size : self.num_replicas]
        start, self._skip = self._skip, 0
        if self.with_epoch:
            return iter([(i, self.epoch) for i in mine[start:]])
        return iter(mine[start:])

    def __len__(self) -> int:
        return self.num_samples


class ResumableDataLoader(DataLoader):
    """A shuffling ``DataLoader`` whose position in the epoch is part of its ``state_dict``.

    Args:
        dataset: map-style dataset.
        batch_size: samples per batch.
        shuffle: seeded per-epoch shuffle (:class:`EpochShuffleSampler`).
        seed: data-order seed.
        drop_last: drop the last incomplete batch of each rank.
        with_epoch: the sampler yields ``(index, epoch)`` (see :class:`EpochShuffleSampler`).
        **kwargs: any other ``DataLoader`` argument (num_workers, collate_fn, persistent_workers, ...)
            except ``sampler`` / ``batch_sampler``.

    ``state_dict()`` is ``{"version", "epoch", "batches", "batch_size", "seed", "shuffle"}``:
    the epoch of the current iterator and how many batches it has yielded.
    """

    def __init__(
        self,
        dataset: Dataset,
        batch_size: int = 1,
        shuffle: bool = True,
        seed: int = 0,
        drop_last: bool = False,
        with_epoch: bool = False,
        **kwargs: Any,
    ) -> None:
        for key in ("sampler", "batch_sampler"):
            if kwargs.get(key) is not None:
                raise ValueError(f"ResumableDataLoader: '{key}' is built in (EpochShuffleSampler); do not pass one")
            kwargs.pop(key, None)
        kwargs.pop("generator", None)
        sampler = EpochShuffleSampler(len(dataset), shuffle=shuffle, seed=seed,  # type: ignore[arg-type]
                                      with_epoch=with_epoch)
        super().__init__(dataset, batch_size=batch_size, sampler=sampler, drop_last=drop_last, **kwargs)
        self.seed = int(seed)
        self.shuffle_data = bool(shuffle)
        self._epoch = 0
        self._yielded = 0

    def __iter__(self):  # type: ignore[override]
        sampler: EpochShuffleSampler = self.sampler  # type: ignore[assignment]
        self._epoch = sampler.epoch
        self._yielded = sampler._skip // self.batch_size  # batches already consumed before a resume
        for batch in super().__iter__():
            self._yielded += 1
            yield batch

    def state_dict(self) -> dict[str, Any]:
        return {
            "version": STATE_VERSION,
            "epoch": self._epoch,
            "batches": self._yielded,
            "batch_size": self.batch_size,
            "seed": self.seed,
            "shuffle": self.shuffle_data,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue where ``state`` was taken; an epoch that was finished continues with the next one."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"data loader state: version {state.get('version')!r}, expected {STATE_VERSION}")
        for key, mine in (("batch_size", self.batch_size), ("seed", self.seed), ("shuffle", self.shuffle_data)):
            if state[key] != mine:
                raise ValueError(
                    f"resume: the checkpoint's train loader had {key}={state[key]}, this run has {mine}; "
                    "the data order cannot be continued"
                )
        sampler: EpochShuffleSampler = self.sampler  # type: ignore[assignment]
        epoch, batches = int(state["epoch"]), int(state["batches"])
        if batches >= len(self):
            epoch, batches = epoch + 1, 0
        sampler.set_epoch(epoch)
        sampler.skip_next(min(batches * self.batch_size, sampler.num_samples))  # after set_epoch (it clears)
        self._epoch, self._yielded = epoch, batches


def cbgs_indices(frame_labels: Sequence[np.ndarray], num_classes: int, seed: int = 0) -> list[int]:
    """mmdet3d's ``CBGSDataset`` rule: the frame indices of one class-balanced epoch.

    Every frame is listed once per class it contains (D listings in all); class c, listed by n_c frames,
    then gets ``int(n_c * (1 / K) / (n_c / D))`` = about D / K frames drawn from its own n_c with replacement,
    so each class is in about the same number of frames and the epoch has about D frames. K is the number of
    classes some frame contains: mmdet3d uses all of its classes (the same on nuScenes, where every class
    occurs; it divides by zero for a class that does not), which would shorten the epoch on data without them.

    Args:
        frame_labels: per frame, the class indices of its (valid) boxes, any order and repeats.
        num_classes: number of detection classes (labels must be below it).
        seed: the draw's seed (mmdet3d draws once, from the global RNG, when the wrapper is built).
    Returns:
        indices into ``frame_labels``, class by class (the loader shuffles them).
    """
    if int(num_classes) < 1:
        raise ValueError(f"cbgs: num_classes={num_classes}: expected >= 1")
    per_class: list[list[int]] = [[] for _ in range(int(num_classes))]
    for i, labels in enumerate(frame_labels):
        for c in np.unique(np.asarray(labels, dtype=np.int64).reshape(-1)):
            if not 0 <= c < num_classes:
                raise ValueError(f"cbgs: frame {i} has box label {c}; expected 0..{num_classes - 1}")
            per_class[c].append(i)
    listed = sum(len(v) for v in per_class)
    if listed == 0:
        raise ValueError("data.cbgs=true: no training frame has a box; class balancing needs labelled frames")
    rng = np.random.default_rng([int(seed), 0xCB65])
    present = sum(1 for v in per_class if v)
    out: list[int] = []
    for frames in per_class:
        if frames:
            ratio = (1.0 / present) / (len(frames) / listed)
            out += rng.choice(frames, int(len(frames) * ratio)).tolist()
    return out


def frame_box_labels(dataset: Dataset, index: int) -> np.ndarray:
    """The class indices of frame ``index``'s boxes without loading it where the data set has an index.

    nuScenes records: ``box_labels`` of the boxes with LiDAR or radar points (mmdet3d's ``valid_flag``);
    synthetic frames (``load_frame``) and other data sets: the loaded frame's ``box_labels``.
    """
    if isinstance(dataset, Subset):
        return frame_box_labels(dataset.dataset, int(dataset.indices[index]))
    records = getattr(dataset, "records", None)
    if records is not None:
        rec = records[index]
        valid = (np.asarray(rec["num_lidar_pts"]) + np.asarray(rec["num_radar_pts"])) > 0
        return np.asarray(rec["box_labels"])[valid]
    frame = dataset.load_frame(index) if hasattr(dataset, "load_frame") else dataset[index]
    labels = frame.get("box_labels")
    return np.zeros(0, np.int64) if labels is None else np.asarray(labels).reshape(-1)


class CBGSDataset(Dataset):
    """A training set with its frames repeated by :func:`cbgs_indices` (items: ``index`` or ``(index, epoch)``).

    Args:
        dataset: the training set (map-style; nuScenes items may be ``(index, epoch)`` pairs, passed on).
        num_classes: number of detection classes.
        seed: seed of the balancing draw (fixed for the run, as mmdet3d draws once).
    """

    def __init__(self, dataset: Dataset, num_classes: int, seed: int = 0) -> None:
        self.balanced_dataset = dataset
        self.indices = cbgs_indices([frame_box_labels(dataset, i) for i in range(len(dataset))],  # type: ignore[arg-type]
                                    num_classes, seed)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, item: int | tuple[int, int]) -> Any:
        if isinstance(item, tuple):
            return self.balanced_dataset[(self.indices[item[0]], item[1])]
        return self.balanced_dataset[self.indices[item]]
