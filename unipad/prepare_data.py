"""Render a run's synthetic data before training: ``python prepare_data.py [workers=N] [splits=train,val] [overrides]``.

The overrides are ``train.py``'s (``preset=paper data=synthetic``, ``data.cache_dir=...``): the data node is composed
and instantiated exactly as the run will, so the frames land under the cache file names (and keys) the run reads.

* ``data=synthetic``: every frame of the chosen splits that is not in ``data.cache_dir`` yet is generated in
  ``workers`` processes (default: every core; each casts rays on one Open3D thread, as a DataLoader worker does)
  and written atomically by :class:`unipad.data.synthetic.dataset.SyntheticDataset`. A full-resolution frame takes
  ~3.5 s of one core here, a cached one ~0.05 s to read: filling the cache on all cores first keeps a GPU run
  from waiting on the first epoch's frames (docs/benchmarks.md, "Data").
* ``data=synthetic_nuscenes``: the nuScenes-format export is written (once per configuration; in this process).

Nothing is skipped silently: the summary counts frames generated and frames already cached, the bytes written and
the frames per second.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence

from hydra.utils import instantiate
from omegaconf import DictConfig
from torch.utils.data import Subset

from unipad.data.synthetic.datamodule import SyntheticDataModule
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.nuscenes_datamodule import SyntheticNuScenesDataModule

__all__ = ["SPLITS", "prepare"]

log = logging.getLogger("unipad")

SPLITS = ("train", "val")
_DATASETS: dict[str, SyntheticDataset] = {}  # the datasets a forked worker renders (set before the fork)


def _render(job: tuple[str, int]) -> tuple[str, int, float, int]:
    """(split, index) -> (split, index, seconds, bytes written): one frame generated into the cache."""
    split, index = job
    ds = _DATASETS[split]
    t0 = time.perf_counter()
    ds.load_frame(index)
    path = ds.cache_path(*ds.locate(index))
    return split, index, time.perf_counter() - t0, os.path.getsize(path)


def _frames(ds) -> tuple[SyntheticDataset, list[int]]:
    """The SyntheticDataset behind a split and the indices the split reads (a label-fraction Subset: some)."""
    if isinstance(ds, Subset):
        return ds.dataset, list(ds.indices)
    return ds, list(range(len(ds)))


def prepare(overrides: Sequence[str], compose: Callable[[list[str]], DictConfig], workers: int | None = None,
            splits: Sequence[str] = SPLITS) -> dict:
    """Fill the cache (``data=synthetic``) or write the export (``data=synthetic_nuscenes``) of the composed run.

    Returns the summary dict that is also logged: ``generated``, ``cached`` (frames found), ``bytes``,
    ``seconds``, ``frames_per_s``, ``workers``, ``cache_dir`` (or ``root`` of an export).
    """
    unknown = [s for s in splits if s not in SPLITS]
    if unknown or not splits:
        raise ValueError(f"prepare_data: splits={','.join(splits)}: expected a comma list of {', '.join(SPLITS)}")
    if workers is not None and workers < 1:
        raise ValueError(f"prepare_data: workers={workers}: expected a positive number of processes")
    cfg = compose(list(overrides))
    t0 = time.perf_counter()
    dm = instantiate(cfg.data)  # a synthetic_nuscenes export is written here
    if isinstance(dm, SyntheticNuScenesDataModule):
        seconds = time.perf_counter() - t0
        log.info("prepare_data: nuScenes-format export ready at %s (%.1f s)", dm.root, seconds)
        return {"root": str(dm.root), "seconds": seconds}
    if not isinstance(dm, SyntheticDataModule):  # a ValueError: bad input, one line from the tool
        raise ValueError(  # noqa: TRY004
            f"prepare_data: data={cfg.data.get('_target_')} reads an existing data set; there is "
            "nothing to render (the tool fills data=synthetic's cache or writes data=synthetic_nuscenes)")
    if dm.cache_dir is None:
        raise ValueError("prepare_data: data.cache_dir=null: the synthetic frames would not be kept; set a folder")
    dm.setup("fit")
    jobs, cached = [], 0
    for split in splits:
        ds = dm.train_set if split == "train" else dm.val_set
        if ds is None:
            continue
        base, indices = _frames(ds)
        _DATASETS[split] = base
        for index in indices:
            if os.path.exists(base.cache_path(*base.locate(index))):
                cached += 1
            else:
                jobs.append((split, index))
    n_proc = min(len(jobs), workers or os.cpu_count() or 1) or 1
    log.info("prepare_data: %d frames to render, %d already cached in %s; %d processes", len(jobs), cached,
             dm.cache_dir, n_proc)
    done, written, t1 = 0, 0, time.perf_counter()
    if n_proc == 1:
        results = map(_render, jobs)
        pool = None
    else:
        pool = mp.get_context("fork").Pool(n_proc)
        results = pool.imap_unordered(_render, jobs)
    try:
        for split, index, seconds, size in results:
            done += 1
            written += size
            log.info("prepare_data: %s frame %d rendered in %.1f s (%d of %d)", split, index, seconds, done, len(jobs))
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
        _DATASETS.clear()
    seconds = time.perf_counter() - t1
    summary = {"generated": done, "cached": cached, "bytes": written, "seconds": seconds,
               "frames_per_s": done / seconds if done and seconds > 0 else 0.0, "workers": n_proc,
               "cache_dir": str(dm.cache_dir)}
    log.info("prepare_data: %d frames rendered (%.2f frames/s, %.1f MB), %d were cached; cache %s", done,
             summary["frames_per_s"], written / 1e6, cached, dm.cache_dir)
    return summary
