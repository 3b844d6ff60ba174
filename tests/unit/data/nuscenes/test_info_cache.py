"""The nuScenes info cache re-validates its tables and locks its builds; bad tables and empty keyframes are named.

On the tiny synthetic export of conftest.py (2 train + 1 val scene, 2 frames each): the stale-cache cases of issue 35
(boxes moved after caching, a re-export into the same folder; a negative size is in
tests/integration/test_bad_input.py), two processes building one cache file, empty / malformed tables, and a
keyframe with no point inside the volume.
"""
from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from unipad.data.nuscenes import prepare, reader
from unipad.data.nuscenes.datamodule import NuScenesDataModule
from unipad.data.nuscenes.validate import BadSampleError
from unipad.data.synthetic.export_nuscenes import export_nuscenes
from unipad.data.synthetic.world import SyntheticWorld
from unipad.data.transforms import PointRangeFilter

VERSION = "v1.0-mini"


@pytest.fixture
def root(nuscenes_export, tmp_path) -> Path:  # conftest.py: 2 + 1 scenes of 2 frames; a copy to break
    return Path(shutil.copytree(nuscenes_export, tmp_path / "root"))


def _dm(root: Path, cache: Path, **kw) -> NuScenesDataModule:
    args = dict(sweeps=1, cameras=[], cache_dir=str(cache), progress=False, train_transforms=[])
    return NuScenesDataModule(str(root), **{**args, **kw})


def _ensure(root: Path, cache: Path) -> prepare.InfoCache:
    return prepare.ensure_infos(root, VERSION, None, str(cache), 0, "error", progress=False)


def test_moved_boxes_rebuild_the_cache_and_a_touch_does_not(root, tmp_path, caplog):
    """Issue 35: after every box moved 5 m, training used the cached boxes (keyed by the data root only)."""
    cache = tmp_path / "cache"
    old = _ensure(root, cache)
    assert set(old.header["tables"]) >= {"sample_annotation.json", "sample_data.json"}
    assert "splits.json" not in old.header["tables"]
    ann = root / VERSION / "sample_annotation.json"
    rows = json.loads(ann.read_text())
    for r in rows:
        r["translation"][0] += 5.0  # global x
    ann.write_text(json.dumps(rows))
    stale = rf"^info cache {old.path}: table {VERSION}/sample_annotation\.json changed \(\d+ -> \d+ bytes\) since the"
    with pytest.raises(prepare.StaleCacheError, match=stale + " cache was built$"):
        prepare.load_infos(old.path, root, VERSION)
    with caplog.at_level(logging.INFO, logger="unipad"):
        new = _ensure(root, cache)
    lines = [m for m in caplog.messages if "sample_annotation.json changed" in m]
    assert len(lines) == 1 and lines[0].endswith("; building it") and str(old.path) in lines[0]
    assert new.path == old.path
    shift = new.records[0]["boxes"][:, :2] - old.records[0]["boxes"][:, :2]
    np.testing.assert_allclose(np.linalg.norm(shift, axis=1), 5.0, atol=1e-6)  # a rigid map of a 5 m shift
    # a table touched (or copied) with the same bytes is the same table: no rebuild
    os.utime(ann, ns=(1, 1))
    mtime = os.stat(new.path).st_mtime_ns
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="unipad"):
        again = _ensure(root, cache)
    assert os.stat(new.path).st_mtime_ns == mtime and not caplog.messages
    np.testing.assert_array_equal(again.records[0]["boxes"], new.records[0]["boxes"])


def test_a_reexport_into_the_same_folder_rebuilds_the_cache(root, tmp_path):
    """Issue 35: after a re-export into the same folder the run named a LiDAR file that no longer existed."""
    cache = tmp_path / "cache"
    first = _dm(root, cache)
    first.setup()
    old_path = root / first.train_set.records[0]["lidar_path"]
    world = SyntheticWorld(image_size=(16, 24), lidar_azimuth_steps=32, n_objects=2)
    export_nuscenes(root, world, seed=3, train_scenes=1, val_scenes=1, frames_per_scene=1, overwrite=True)
    assert not old_path.exists()  # the files of the first export are gone
    d = _dm(root, cache)
    d.setup()
    assert all((root / r["lidar_path"]).is_file() for r in d.train_set.records)
    assert len(d.train_set[0]["points"]) > 0


def test_two_processes_building_one_cache_file_take_turns(root, tmp_path):
    """Two ``python -m unipad.data.nuscenes.prepare --out F`` at once: without the lock one removed the parts folder
    the other was writing. Both end 0 here and the file holds every keyframe."""
    out = tmp_path / "infos.pkl"
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=prepare.main, args=(["--root", str(root), "--out", str(out), "--quiet"],))
             for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]
    cache = prepare.load_infos(out, root, VERSION)
    assert len(cache.records) == 6 and not Path(f"{out}.parts").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_the_cache_file_follows_the_umask(root, tmp_path):
    old = os.umask(0o027)
    try:
        path = _ensure(root, tmp_path / "cache").path
    finally:
        os.umask(old)
    assert os.stat(path).st_mode & 0o777 == 0o640  # was 0600 (mkstemp)


@pytest.mark.parametrize(("table", "content", "message"), [
    ("sample", b"", r"table v1\.0-mini/sample\.json is empty \(0 bytes\); expected a JSON list of records$"),
    ("sample_data", b"[{\"token\": ", r"table v1\.0-mini/sample_data\.json is not valid JSON \(Expecting value"),
    ("scene", b"{}", r"table v1\.0-mini/scene\.json holds a JSON dict; expected a list of records$"),
    ("ego_pose", b"[1, 2]", r"table v1\.0-mini/ego_pose\.json: record 0 is not an object with a 'token'$"),
    ("category", b"[]", r"table v1\.0-mini/category\.json holds no records$"),
])
def test_empty_or_malformed_tables_are_named(root, table, content, message):
    (root / VERSION / f"{table}.json").write_bytes(content)
    with pytest.raises(ValueError, match=rf"^data\.root={root}: {message}") as e:
        reader.load_devkit(root, VERSION)
    assert "\n" not in str(e.value)


def test_a_keyframe_with_no_point_inside_the_volume_is_a_bad_sample(root, tmp_path, caplog):
    """Issue 35: on_bad_sample=skip did not skip it (collate then failed naming no file)."""
    cache = tmp_path / "cache"
    far = PointRangeFilter([-8, -8, -3, 8, 8, 3])
    d = _dm(root, cache, point_range=[-8, -8, -3, 8, 8, 3])
    d.setup()
    rec = d.train_set.records[0]
    lidar = root / rec["lidar_path"]
    pts = np.fromfile(lidar, np.float32).reshape(-1, 5)
    pts[:, 0] += 1000.0  # every point of this keyframe lies outside the volume
    pts.tofile(lidar)
    with pytest.raises(BadSampleError, match=rf"^{lidar}: sample {rec['sample_token']}: no LiDAR point left after "
                                             r"the transforms \(point range / augmentation\)"):
        d.train_set[0]
    s = _dm(root, cache, point_range=far.pc_range.tolist(), on_bad_sample="skip")
    s.setup()
    with caplog.at_level(logging.WARNING, logger="unipad"):
        got = s.train_set[0]
    assert got["sample_token"] == s.train_set.records[1]["sample_token"] and len(got["points"]) > 0
    assert str(lidar) in caplog.text and list(s.train_set.skipped) == [0]
