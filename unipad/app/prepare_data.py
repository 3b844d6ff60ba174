"""Render a run's synthetic data before training: ``python prepare_data.py [workers=N] [splits=train,val] [overrides]``.

The overrides are ``train.py``'s (``preset=paper data=synthetic``, ``data.cache_dir=...``): the data node is composed
and instantiated exactly as the run will, so the frames land under the cache file names (and keys) the run reads.

* ``data=synthetic``: every frame of the chosen splits is made valid in ``data.cache_dir`` by ``workers`` processes
  (default: every core; each casts rays on one Open3D thread, as a DataLoader worker does): a frame already there
  is read and checked (``SyntheticDataset.frame_problem``: keys, shapes, dtypes, finite values, at least one point),
  a missing one is generated and a damaged one (truncated, NaN points, ...) re-rendered, each written atomically by
  :class:`unipad.data.synthetic.dataset.SyntheticDataset`; temp files of writers that died are removed first.
  A full-resolution frame takes ~3.5 s of one core here, a cached one ~0.05 s to read and check: filling the cache
  on all cores first keeps a GPU run from waiting on the first epoch's frames (docs/benchmarks.md, "Data").
* ``data=synthetic_nuscenes``: the nuScenes-format export is written (once per configuration; in this process) and
  its info cache built (when ``data.cache_dir`` or ``data.info_cache`` keeps it), each under a lock (two processes
  on one export: one writes, the other waits and reads it).

Nothing is skipped silently: the summary counts frames generated, frames re-rendered because the cached file was
damaged (each also named in a warning) and valid frames already cached, the bytes written and the frames per second.
Two ``prepare_data.py`` on one cache are safe: a frame cache's files are each renamed into place whole (both
processes may render a frame, neither reads a partial one); an export and its info cache are written once.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import Subset

from unipad.artifacts.checkpoint import remove_stale_temps
from unipad.data.synthetic.datamodule import SyntheticDataModule
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.nuscenes_datamodule import SyntheticNuScenesDataModule

__all__ = ["SPLITS", "prepare"]

log = logging.getLogger("unipad")

SPLITS = ("train", "val")
_DATASETS: dict[str, SyntheticDataset] = {}  # the datasets a forked worker renders (set before the fork)


def _render(job: tuple[str, int]) -> tuple[str, int, str, float, int]:
    """(split, index) -> (split, index, how, seconds, bytes written): one frame checked, rendered if needed (how =
    "cached", "generated" or "repaired", see ``SyntheticDataset.ensure_cached``)."""
    split, index = job
    ds = _DATASETS[split]
    t0 = time.perf_counter()
    how = ds.ensure_cached(index)
    size = 0 if how == "cached" else os.path.getsize(ds.cache_path(*ds.locate(index)))
    return split, index, how, time.perf_counter() - t0, size


def _frames(ds) -> tuple[SyntheticDataset, list[int]]:
    """The SyntheticDataset behind a split and the indices the split reads (a label-fraction Subset: some)."""
    if isinstance(ds, Subset):
        return ds.dataset, list(ds.indices)
    return ds, list(range(len(ds)))


def prepare(overrides: Sequence[str], compose: Callable[[list[str]], DictConfig], workers: int | None = None,
            splits: Sequence[str] = SPLITS) -> dict:
    """Fill the cache (``data=synthetic``) or write the export (``data=synthetic_nuscenes``) of the composed run.

    Returns the summary dict that is also logged: ``generated`` (frames that were missing), ``repaired`` (damaged
    files re-rendered), ``cached`` (valid frames found), ``bytes`` (written), ``seconds``, ``frames_per_s``
    (rendered frames), ``workers``, ``cache_dir`` (or ``root`` of an export).
    """
    unknown = [s for s in splits if s not in SPLITS]
    if unknown or not splits:
        raise ValueError(f"prepare_data: splits={','.join(splits)}: expected a comma list of {', '.join(SPLITS)}")
    if workers is not None and workers < 1:
        raise ValueError(f"prepare_data: workers={workers}: expected a positive number of processes")
    cfg = compose(list(overrides))
    t0 = time.perf_counter()
    dm = instantiate(cfg.data)  # a synthetic_nuscenes export is written here
    paste = OmegaConf.select(cfg, "augment.object_paste") is not None  # gt_paste=...: its object database
    if isinstance(dm, SyntheticNuScenesDataModule) or (paste and not isinstance(dm, SyntheticDataModule)):
        summary: dict = {"root": str(dm.root), "seconds": time.perf_counter() - t0}
        if isinstance(dm, SyntheticNuScenesDataModule):
            if dm.cache_dir is not None or dm.info_cache is not None:  # kept on disk: build it now, under its lock
                dm.prepare_data()
            summary["seconds"] = time.perf_counter() - t0
            log.info("prepare_data: nuScenes-format export ready at %s (%.1f s)", dm.root, summary["seconds"])
        if paste:  # built once from the training split (atomic, under a lock; reused when its key matches)
            from unipad.augment.gt_database import attach_object_paste

            dm.setup("fit")
            summary["gt_database"] = [str(db.path) for db in attach_object_paste(dm.train_set)]
            summary["seconds"] = time.perf_counter() - t0
            log.info("prepare_data: GT-paste database %s", ", ".join(summary["gt_database"]))
        return summary
    if not isinstance(dm, SyntheticDataModule):  # a ValueError: bad input, one line from the tool
        raise ValueError(  # noqa: TRY004
            f"prepare_data: data={cfg.data.get('_target_')} reads an existing data set; there is "
            "nothing to render (the tool fills data=synthetic's cache, writes data=synthetic_nuscenes, or builds the "
            "GT-paste database of gt_paste=official)")
    if dm.cache_dir is None:
        raise ValueError("prepare_data: data.cache_dir=null: the synthetic frames would not be kept; set a folder")
    dm.setup("fit")
    stale = remove_stale_temps(dm.cache_dir) if os.path.isdir(dm.cache_dir) else []
    if stale:
        log.info("prepare_data: removed %d temp file(s) of writers that died in %s", len(stale), dm.cache_dir)
    jobs, present = [], 0
    for split in splits:
        ds = dm.train_set if split == "train" else dm.val_set
        if ds is None:
            continue
        base, indices = _frames(ds)
        _DATASETS[split] = base
        jobs += [(split, index) for index in indices]
        present += sum(os.path.exists(base.cache_path(*base.locate(i))) for i in indices)
    n_proc = min(len(jobs), workers or os.cpu_count() or 1) or 1
    log.info("prepare_data: %d frames, %d of them in %s to check, %d to render; %d processes", len(jobs), present,
             dm.cache_dir, len(jobs) - present, n_proc)
    counts, written, t1 = {"cached": 0, "generated": 0, "repaired": 0}, 0, time.perf_counter()
    if n_proc == 1:
        results = map(_render, jobs)
        pool = None
    else:
        pool = mp.get_context("fork").Pool(n_proc)
        results = pool.imap_unordered(_render, jobs)
    try:
        for split, index, how, seconds, size in results:
            counts[how] += 1
            written += size
            if how != "cached":
                log.info("prepare_data: %s frame %d %s in %.1f s (%d of %d checked)", split, index,
                         "rendered" if how == "generated" else "re-rendered", seconds, sum(counts.values()), len(jobs))
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
        _DATASETS.clear()
    seconds = time.perf_counter() - t1
    done = counts["generated"] + counts["repaired"]
    summary = {**counts, "bytes": written, "seconds": seconds,
               "frames_per_s": done / seconds if done and seconds > 0 else 0.0, "workers": n_proc,
               "cache_dir": str(dm.cache_dir)}
    log.info("prepare_data: %d frames rendered (%.2f frames/s, %.1f MB), %d damaged ones re-rendered, %d were cached "
             "and valid; cache %s", counts["generated"], summary["frames_per_s"], written / 1e6, counts["repaired"],
             counts["cached"], dm.cache_dir)
    return summary
