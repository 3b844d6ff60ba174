"""The synthetic frame cache checks every file it reads and survives concurrent writers.

A damaged cached frame (truncated, NaN points, no points, a wrong dtype or key, another frame's file) is re-rendered
with one warning naming the file, before any transform sees it; files follow the umask; an unwritable cache is one
line; two processes filling one cache leave every frame whole (fault injection with multiprocessing).
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
from pathlib import Path

import numpy as np
import pytest

from unipad.data.synthetic.datamodule import SyntheticDataModule
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.world import SyntheticWorld
from unipad.data.transforms import PointRangeFilter


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return SyntheticWorld(image_size=(16, 24), lidar_azimuth_steps=32, n_objects=2)


def _ds(world, cache: Path, frames: int = 2, **kw) -> SyntheticDataset:
    return SyntheticDataset(world, 0, [0], frames, str(cache), **{"load_images": False, **kw})  # no camera rendering


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _rewrite(change):
    def damage(path: Path) -> None:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        change(arrays)
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    return damage


def _nan_points(a):
    a["points"][3, 1] = np.nan


def _no_points(a):
    for k in ("points", "point_labels", "point_instances"):
        a[k] = a[k][:0]


def _float64_boxes(a):
    a["boxes"] = a["boxes"].astype(np.float64)


def _no_labels(a):
    del a["point_labels"]


def _other_frame(a):
    a["frame"] = np.asarray(1)


@pytest.mark.parametrize(("damage", "problem"), [
    (_truncate, r"unreadable \(BadZipFile: "),
    (_rewrite(_nan_points), r"NaN or Inf in \['points'\]"),
    (_rewrite(_no_points), r"no LiDAR point \(empty 'points'\)"),
    (_rewrite(_float64_boxes), r"'boxes' is float64 \[\d+, 9\], expected float32 \[\d+, 9\]"),
    (_rewrite(_no_labels), r"missing keys \['point_labels'\]"),
    (_rewrite(_other_frame), r"holds scene 0 frame 1 seed 0, expected scene 0 frame 0 seed 0"),
], ids=["truncated", "nan_points", "no_points", "wrong_dtype", "missing_key", "other_frame"])
def test_a_damaged_cached_frame_is_rerendered_naming_the_file(world, tmp_path, caplog, damage, problem):
    ds = _ds(world, tmp_path)
    fresh = ds.load_frame(0)  # written to the cache
    path = Path(ds.cache_path(0, 0))
    damage(path)
    seen = []
    ds.transform = lambda frame, rng: seen.append(frame) or frame  # a transform sees only the checked frame
    with caplog.at_level(logging.WARNING, logger="unipad"):
        ds[0]
    assert len(caplog.messages) == 1 and caplog.messages[0].startswith(f"synthetic frame cache: {path}: ")
    assert caplog.messages[0].endswith("; re-rendering it") and __import__("re").search(problem, caplog.messages[0])
    np.testing.assert_array_equal(seen[0]["points"], fresh["points"])
    assert ds.ensure_cached(0) == "cached"  # the file was rewritten whole
    assert ds.frame_problem(ds._read(str(path)), 0, 0) is None


def test_ensure_cached_counts_and_the_files_follow_the_umask(world, tmp_path):
    ds = _ds(world, tmp_path, load_images=True)
    old = os.umask(0o027)
    try:
        assert ds.ensure_cached(0) == "generated" and ds.ensure_cached(0) == "cached"
    finally:
        os.umask(old)
    path = Path(ds.cache_path(0, 0))
    assert path.stat().st_mode & 0o777 == 0o640  # mkstemp made it 0600
    with np.load(path) as z:
        z = {k: z[k] for k in z.files}
    del z["images"]  # a camera frame's file without its images
    np.savez(path, **z)
    assert ds.ensure_cached(0) == "repaired" and ds.ensure_cached(0) == "cached"
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_an_unwritable_cache_is_one_line(world, tmp_path):
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(ValueError, match=rf"^data\.cache_dir={tmp_path / 'file'}: cannot write the frame cache "
                                         r"\((FileExistsError|NotADirectoryError): .*\); expected a writable folder"):
        _ds(world, tmp_path / "file").load_frame(0)


def test_no_point_inside_the_volume_names_the_frame(world, tmp_path):
    ds = _ds(world, tmp_path, transform=PointRangeFilter([500, 500, -3, 510, 510, 3]))
    with pytest.raises(ValueError, match=rf"^{ds.cache_path(0, 1)}: scene syn-0-00000 frame 1: no LiDAR point left "
                                         r"after the transforms \(point range\)"):
        ds[1]


def test_a_tiny_label_fraction_says_it_trains_on_one_frame(world, caplog):
    dm = SyntheticDataModule(world, train_scenes=2, val_scenes=0, frames_per_scene=4, label_fraction=0.0001)
    with caplog.at_level(logging.INFO, logger="unipad"):
        dm.setup()
    assert len(dm.train_set) == 1
    assert caplog.messages == ["synthetic train: data.label_fraction=0.0001 keeps 1 frame of 8 (0.0001 x 8 = 0.0008 "
                               "rounds up to 1: training on a single labelled frame)"]


def _fill(world, cache: str, order: list[int], start, seen) -> None:
    ds = SyntheticDataset(world, 0, [0, 1], 2, cache, load_images=False)
    start.wait()
    for i in order:
        seen.put(ds.ensure_cached(i))


def test_two_processes_filling_one_cache_leave_every_frame_whole(world, tmp_path):
    """Fault injection: two writers of the same frames at once (as two ``prepare_data.py``, or DataLoader workers of
    two runs sharing ``data.cache_dir``) race on every file; each rename puts one writer's whole frame in place, so
    neither ever reads a partial file of the other (it would re-render it: "repaired")."""
    ctx = mp.get_context("fork")
    start, seen = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_fill, args=(world, str(tmp_path), order, start, seen))
             for order in ([0, 1, 2, 3], [3, 2, 1, 0, 1, 2, 3])]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]
    how = [seen.get(timeout=5) for _ in range(11)]
    assert "repaired" not in how and how.count("generated") >= 4
    ds = SyntheticDataset(world, 0, [0, 1], 2, str(tmp_path), load_images=False)
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(ds.cache_path(*ds.locate(i))) for i in range(4))
    for i in range(4):
        assert ds.frame_problem(ds._read(ds.cache_path(*ds.locate(i))), *ds.locate(i)) is None
