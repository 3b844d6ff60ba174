"""Fault injection at the end of a run: a full disk at each atomic write in turn.

One run is trained once (the reference, uninterrupted); its folder is copied as a kill would leave it while epoch
1's validation was being written (``last.ckpt`` at step 1, after epoch 0). That copy is resumed (``resume=auto``:
it trains epoch 1, the run's last, and makes a run's end writes) once per write of ``END_WRITES``, each resume
meeting a full disk at that write: the temp file is cut to half, as a write that ran out of space, and the write
raises ``OSError(ENOSPC)`` without a file name, as ``write()`` / ``fsync()`` do. Each resume starts from what the
previous full disk left, so the chain also covers a resume after each of them. After each: one ``error:`` line
naming the file, no temp file, every file present complete, loadable and with the umask's mode, the refused file
as it was (or still absent). A last ``resume=auto`` with space again must end with the reference's files (export and checkpoint
tensors ``torch.equal``, the same metrics and summary).

The injection point is ``unipad.artifacts.checkpoint.follow_umask``, which every atomic writer (``atomic_path``,
``atomic_torch_save``, ``write_json``) calls once its temp file is written, just before the rename.
"""
from __future__ import annotations

import contextlib
import copy
import csv
import errno
import io
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
import yaml

from tests.conftest import compose_config
from unipad.app.run import guarded_train
from unipad.artifacts import checkpoint

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]

# one frame per epoch: step 1 ends epoch 0 (validation, last.ckpt), step 2 = epoch 1 ends the run
COMMON = [
    "preset=test", "logger=csv", "callbacks.render_maps=null", "validate_before_fit=false",
    "data.frames_per_scene=1", "trainer.max_steps=2", "trainer.max_epochs=10", "checkpoint_every_n_steps=0",
    "trainer.deterministic=true", "threads=1", "trainer.enable_progress_bar=false", "resume=auto",
]
# the atomic writes of a resume of the killed copy, in order (target file, relative to the run folder)
END_WRITES = ["config.yaml", "csv/metrics.csv", "metrics.json", "checkpoints/last.ckpt", "pretrained.pt",
              "summary.json"]
_real_follow_umask = checkpoint.follow_umask


class AtomicWrites:
    """Stand-in for ``follow_umask``: records each atomic write's target (relative to ``root``) and calls
    ``hook(target, tmp)`` first, with the temp file written and not yet renamed."""

    def __init__(self, root: Path, hook: Callable[[str, Path], None] | None = None):
        self.root, self.hook, self.targets = root, hook, []

    def __call__(self, tmp: str | os.PathLike) -> None:
        tmp = Path(tmp)
        target = (tmp.parent / checkpoint._TEMP.match(tmp.name)["target"]).relative_to(self.root).as_posix()
        self.targets.append(target)
        if self.hook is not None:
            self.hook(target, tmp)
        _real_follow_umask(tmp)


def disk_full_at(name: str) -> Callable[[str, Path], None]:
    """An ``AtomicWrites`` hook: at the write of ``name``, half the temp file is written and the disk is full."""
    def hook(target: str, tmp: Path) -> None:
        if target == name:
            os.truncate(tmp, tmp.stat().st_size // 2)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return hook


def _at(cfg, run: Path):
    """``cfg`` with its run folder at ``run``."""
    cfg = copy.deepcopy(cfg)
    cfg.paths.run_dir = cfg.paths.output_dir = str(run)
    return cfg


def _train(cfg, run: Path, hook=None) -> tuple[int, list[str], list[str]]:
    """``guarded_train`` in ``run`` (as ``python train.py``): (exit code, stderr lines, atomic write targets)."""
    writes, err = AtomicWrites(run, hook), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err):
        mp.setattr(checkpoint, "follow_umask", writes)
        try:
            guarded_train(_at(cfg, run))
            code = 0
        except SystemExit as e:
            code = e.code
    return code, err.getvalue().strip().splitlines(), writes.targets


def _strip_train_s(data: object) -> object:
    """A metrics.json without its training wall time (each run's own), any other file as it is."""
    return {k: v for k, v in data.items() if k != "train_s"} if isinstance(data, dict) else data


def _load(path: Path) -> object:
    """A run-folder file read whole by the reader its kind has (raises on a partial or corrupt file)."""
    if path.suffix in (".ckpt", ".pt"):
        return torch.load(path, map_location="cpu", weights_only=False)
    if path.suffix == ".json":
        return json.loads(path.read_text())
    if path.suffix == ".yaml":
        return yaml.safe_load(path.read_text())
    if path.suffix == ".csv":
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
        if not rows or any(len(r) != len(rows[0]) for r in rows):
            raise ValueError(f"{path}: a partial row")
        return rows
    return path.read_bytes()


def _problems(run: Path) -> list[str]:
    """Temp files left in ``run``, files that do not load whole and files whose mode is not the umask's (as a plain
    ``open(path, "w")`` gives: round 3 found exports and summaries at mkstemp's 0600)."""
    out = [f"temp file {p}" for p in run.rglob("*") if ".tmp" in p.name]
    mode = 0o666 & ~checkpoint.current_umask()
    for path in (p for p in run.rglob("*") if p.is_file() and ".tmp" not in p.name):
        if path.stat().st_mode & 0o777 != mode:
            out.append(f"{path}: mode {path.stat().st_mode & 0o777:o}, expected {mode:o}")
        try:
            _load(path)
        except Exception as e:  # noqa: BLE001 - reported by the test
            out.append(f"{path}: {type(e).__name__}: {e}")
    return out


def _files(run: Path) -> dict[str, bytes]:
    return {p.relative_to(run).as_posix(): p.read_bytes() for p in run.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> dict:
    """The reference run, then the chain of resumes of its killed copy, each with a full disk at the next write of
    ``END_WRITES``; each one's outcome is recorded, the folder checked right after it."""
    base = tmp_path_factory.mktemp("fault")
    cfg = compose_config(COMMON, run_dir=base / "unused")
    reference, run = base / "reference", base / "run"

    def kill_copy(target: str, tmp: Path) -> None:  # epoch 1's validation is being written: copy as a kill leaves it
        if target == "metrics.json" and (reference / target).is_file() and not run.exists():
            shutil.copytree(reference, run, ignore=lambda d, names: [n for n in names if ".tmp" in n])

    code, err, writes = _train(cfg, reference, kill_copy)
    assert code == 0 and run.is_dir(), err
    out = {"reference": reference, "run": run, "reference_writes": writes, "failures": {}}
    for name in END_WRITES:
        before = _files(run)
        code, err, writes = _train(cfg, run, disk_full_at(name))
        after = (run / name).read_bytes() if (run / name).exists() else None
        out["failures"][name] = {"code": code, "err": err, "writes": writes, "problems": _problems(run),
                                 "unchanged": after == before.get(name)}
    code, err, out["resume_writes"] = _train(cfg, run)
    assert code == 0, err
    return out


def test_the_writes_of_a_run_and_of_its_resume_are_the_ones_injected_into(chain):
    """A new atomic writer at the end of a run must join END_WRITES (and so get its full-disk case)."""
    epoch = ["csv/metrics.csv", "csv/metrics.csv", "metrics.json", "checkpoints/last.ckpt"]  # (train, then val rows)
    assert chain["reference_writes"] == ["config.yaml", *epoch, *epoch, "pretrained.pt", "summary.json"]
    assert [f["writes"][-1] for f in chain["failures"].values()] == END_WRITES  # each failed where it was meant to


@pytest.mark.parametrize("name", END_WRITES)
def test_a_full_disk_at_each_write_is_one_line_and_leaves_nothing_half_written(chain, name):
    failure, run = chain["failures"][name], chain["run"]
    assert failure["code"] == 2
    assert failure["err"] == [(f"error: No space left on device writing {run / name}: stopped; no file is "
                               "half-written (free space or give a writable place, then resume with resume=auto)")]
    assert failure["problems"] == []
    assert failure["unchanged"]  # the refused file is the old one, whole, or still absent


def test_resume_after_the_full_disks_ends_with_the_files_of_the_uninterrupted_run(chain):
    ref, run = chain["reference"], chain["run"]
    assert chain["resume_writes"] == ["config.yaml", "summary.json"]  # the export was there: only the summary
    a, b = _load(ref / "pretrained.pt"), _load(run / "pretrained.pt")
    assert a["parts"].keys() == b["parts"].keys()
    for part, sd in a["parts"].items():
        assert sd.keys() == b["parts"][part].keys(), part
        assert all(torch.equal(v, b["parts"][part][k]) for k, v in sd.items()), part
    assert b["metrics"]["global_step"] == a["metrics"]["global_step"] == 2
    assert all(b["metrics"][k] == v for k, v in a["metrics"].items() if k.startswith("val/"))
    ca, cb = _load(ref / "checkpoints" / "last.ckpt"), _load(run / "checkpoints" / "last.ckpt")
    assert ca["global_step"] == cb["global_step"] == 2
    assert ca["state_dict"].keys() == cb["state_dict"].keys()
    assert all(torch.equal(v, cb["state_dict"][k]) for k, v in ca["state_dict"].items())
    for sa, sb in zip(ca["optimizer_states"][0]["state"].values(), cb["optimizer_states"][0]["state"].values(),
                      strict=True):
        assert all(torch.equal(v, sb[k]) for k, v in sa.items())
    train_s = [_load(r / "metrics.json").pop("train_s") for r in (ref, run)]  # wall times: their own
    assert all(t > 0 for t in train_s), train_s
    for name in ("metrics.json", "summary.json"):
        assert _strip_train_s(_load(ref / name)) == _strip_train_s(_load(run / name)), name
    assert _problems(run) == []


def test_metrics_csv_after_the_resumes_has_the_rows_of_the_uninterrupted_run(chain):
    def rows(run: Path) -> list[str]:
        with open(run / "csv" / "metrics.csv", newline="") as f:
            return sorted(json.dumps(r, sort_keys=True) for r in csv.DictReader(f))

    assert rows(chain["reference"]) == rows(chain["run"])
