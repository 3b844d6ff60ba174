"""prepare_data.py: the synthetic frames of a run rendered into its cache by several processes, under the file
names the run reads, identical to frames generated on the fly; cached files verified, damaged ones re-rendered;
two at once on one frame cache or one nuScenes export leave it whole, written once; bad arguments are one line."""
from __future__ import annotations

import importlib.util
import logging
import multiprocessing as mp
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra.utils import instantiate

from tests.conftest import ROOT, compose_config
from unipad.app.cli import compose_train
from unipad.app.prepare_data import prepare
from unipad.data.synthetic import export_nuscenes as exporter

pytestmark = pytest.mark.usefixtures("one_thread")
COMPOSE = compose_train(ROOT / "conf")


def test_fills_the_cache_the_run_reads_and_counts_what_was_there(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    args = ["preset=test", f"data.cache_dir={cache}", "data.frames_per_scene=3", "data.val_frames_per_scene=2"]
    first = prepare(args, COMPOSE, workers=2)
    assert first["generated"] == 3 + 2 and first["cached"] == 0 and first["workers"] == 2
    files = sorted(cache.glob("*.npz"))
    assert len(files) == 5 and first["bytes"] == sum(f.stat().st_size for f in files)
    assert not list(cache.glob(".*.tmp*"))  # every file was renamed into place
    again = prepare(args, COMPOSE, workers=2)
    assert again["generated"] == 0 and again["repaired"] == 0 and again["cached"] == 5
    # the run's own datasets read these files (no generation) and they equal frames made on the fly
    dm = instantiate(compose_config(args).data)
    dm.setup("fit")
    fresh = dm.world.frame(dm.seed, *dm.train_set.locate(1), images=dm.load_images)
    monkeypatch.setattr(type(dm.world), "frame", lambda *a, **k: pytest.fail("a cached frame was regenerated"))
    cached = dm.train_set.load_frame(1)
    assert set(cached) == set(fresh)
    for key, value in fresh.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(cached[key], value, err_msg=key)
    assert len(dm.val_set) == 2 and dm.val_set.load_frame(1) is not None


def test_damaged_files_are_re_rendered_and_counted(tmp_path, caplog):
    """A truncated .npz was counted as cached (existence only) and a NaN frame used silently: every file is now read
    and checked; a damaged one is re-rendered, named in a warning and counted as ``repaired``. A temp file left by a
    writer that died is removed."""
    cache = tmp_path / "cache"
    args = ["preset=test", f"data.cache_dir={cache}", "data.load_images=false"]  # no camera rendering: cheap
    prepare(args, COMPOSE, workers=1, splits=["val"])
    [frame] = cache.glob("*.npz")
    frame.write_bytes(frame.read_bytes()[:1000])
    dead = cache / f".{frame.name}.999999999.abc123.tmp.npz"  # pid 999999999 does not run
    dead.write_bytes(b"partial")
    with caplog.at_level(logging.INFO, logger="unipad"):
        out = prepare(args, COMPOSE, workers=1, splits=["val"])
    assert (out["generated"], out["repaired"], out["cached"]) == (0, 1, 0) and out["bytes"] == frame.stat().st_size
    assert any(m.startswith(f"synthetic frame cache: {frame}: unreadable (BadZipFile") for m in caplog.messages)
    assert not dead.exists() and "1 damaged ones re-rendered, 0 were cached and valid" in caplog.messages[-1]


def test_val_split_only_and_label_fraction_subset(tmp_path):
    cache = tmp_path / "cache"
    out = prepare(["preset=test", f"data.cache_dir={cache}"], COMPOSE, workers=1, splits=["val"])
    assert out["generated"] == 1 and len(list(cache.glob("*.npz"))) == 1
    # a label fraction renders only the training frames the run reads
    out = prepare(["preset=test", f"data.cache_dir={cache}", "data.frames_per_scene=4", "data.label_fraction=0.5"],
                  COMPOSE, workers=1, splits=["train"])
    assert out["generated"] == 2


def test_synthetic_nuscenes_is_exported_and_real_data_refused(tmp_path):
    out = prepare(["preset=test", "data=synthetic_nuscenes", f"data.export_dir={tmp_path}"], COMPOSE)
    root = tmp_path / out["root"].rsplit("/", 1)[-1]
    assert root.is_dir() and (root / "v1.0-mini").is_dir()
    with pytest.raises(ValueError, match=r"^prepare_data: data=unipad\.data\.nuscenes\.datamodule\.NuScenesDataModule "
                                         r"reads an existing data set; there is nothing to render"):
        prepare(["preset=test", "data=nuscenes", f"data.root={root}", "data.version=v1.0-mini"], COMPOSE)
    # with gt_paste the same export's training split gets its object database, built once (the second call reuses it)
    args = ["preset=test", "data=synthetic_nuscenes", f"data.export_dir={tmp_path}", "gt_paste=official",
            "augment.object_paste.min_points=1", f"paths.cache_dir={tmp_path / 'cache'}"]
    (db,) = prepare(args, COMPOSE)["gt_database"]
    mtime = (tmp_path / "cache").joinpath(db).stat().st_mtime_ns
    assert prepare(args, COMPOSE)["gt_database"] == [db] and (tmp_path / "cache").joinpath(db).stat().st_mtime_ns == mtime


@pytest.mark.parametrize(
    "args,message",
    [
        (["workers=0"], r"^error: prepare_data: workers=0: expected a positive number of processes$"),
        (["workers=two"], r"^error: prepare_data: workers=two: expected a positive number of processes$"),
        (["splits=train,test"], r"^error: prepare_data: splits=train,test: expected a comma list of train, val$"),
        (["data.cache_dir=null"], r"^error: prepare_data: data.cache_dir=null: the synthetic frames would not be kept"),
    ],
)
def test_bad_arguments_are_one_line(args, message, tmp_path, capsys, tool_logging):
    """The first case as the real process (exit code 2, one stderr line); the others through the script's ``main`` in
    this process (the same code after the interpreter's start, ~5 s of imports saved per case)."""
    if args == ["workers=0"]:
        res = subprocess.run([sys.executable, "prepare_data.py", "preset=test", *args], cwd=ROOT, capture_output=True,
                             text=True, timeout=300, check=False)
        rc, err = res.returncode, res.stderr
    else:
        spec = importlib.util.spec_from_file_location("prepare_data_script", ROOT / "prepare_data.py")
        script = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(script)
        capsys.readouterr()
        rc, err = script.main(["preset=test", *args]), capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and re.match(message, lines[0]), err


def _twice_at_once(args: list[str], log: Path | None = None) -> list[int]:
    """``prepare(args)`` in two forked processes released at the same moment (two ``prepare_data.py`` on one cache):
    their exit codes. With ``log``, each nuScenes export a process writes appends its PID to that file."""
    ctx = mp.get_context("fork")
    start = ctx.Barrier(2)
    cfg = COMPOSE(list(args))  # composed once, before the fork

    def one() -> None:
        if log is not None:
            real = exporter.export_nuscenes

            def counted(*a, **k):
                with open(log, "a") as f:
                    f.write(f"{os.getpid()}\n")
                return real(*a, **k)

            exporter.export_nuscenes = counted
        start.wait(timeout=60)
        prepare(args, lambda _: cfg, workers=1)

    procs = [ctx.Process(target=one) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
    return [p.exitcode for p in procs]


def test_two_at_once_on_one_frame_cache_leave_every_frame_whole_once(tmp_path):
    cache = tmp_path / "cache"
    args = ["preset=test", f"data.cache_dir={cache}", "data.load_images=false", "data.frames_per_scene=1"]
    assert _twice_at_once(args) == [0, 0]
    files = sorted(cache.iterdir())
    assert len(files) == 1 + 1 and all(f.suffix == ".npz" for f in files), files  # no temp file, no extra file
    again = prepare(args, COMPOSE, workers=1)  # every file read and checked: all cached and valid
    assert (again["generated"], again["repaired"], again["cached"]) == (0, 0, 2)


def test_two_at_once_on_one_nuscenes_export_write_it_once_and_both_read_it(tmp_path):
    """The second waits on the export's lock and reads the first's (was: both exported, and the later rename
    moved the first's folder aside while it was being read)."""
    exports = tmp_path / "exports"
    args = ["preset=test", "data=synthetic_nuscenes", f"data.export_dir={exports}", f"data.cache_dir={tmp_path}",
            "data.frames_per_scene=1"]
    assert _twice_at_once(args, log=tmp_path / "exports.log") == [0, 0]
    assert len((tmp_path / "exports.log").read_text().split()) == 1
    [root] = [p for p in exports.iterdir() if p.is_dir()]  # no .partial-* / .old-* folder left
    assert not [p.name for p in exports.iterdir() if p.name.startswith(".") and not p.name.endswith(".lock")]
    [infos] = tmp_path.rglob("*.pkl")  # one info cache, no temp file or parts folder beside it
    assert not list(tmp_path.rglob("*.tmp*")) and not list(tmp_path.rglob("*.parts"))
    built = infos.stat().st_mtime_ns
    dm = instantiate(compose_config(args).data)
    assert dm.root == root
    dm.prepare_data()  # a run's set-up: loads the cache they built (whole, matching the tables), rebuilds nothing
    assert len(dm.infos.records) == 2 and dm.infos.path == infos and infos.stat().st_mtime_ns == built
