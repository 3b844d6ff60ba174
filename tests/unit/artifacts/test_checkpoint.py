"""Atomic writes, stale temp files, and every reader's refusal of NaN/Inf weights."""
import os

import pytest
import torch
from torch import nn

from unipad.artifacts.checkpoint import atomic_torch_save
from unipad.artifacts.export import export_pretrained
from unipad.artifacts.handoff import load_pretrained


def _net(seed=0):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4), nn.Linear(4, 2))


def test_atomic_save_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "x.pt"
    atomic_torch_save({"v": 1}, path)

    class Boom:
        def __reduce__(self):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        atomic_torch_save({"v": Boom()}, path)
    assert torch.load(path)["v"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["x.pt"]  # no temp file left behind
    assert os.path.getsize(path) > 0


def _dead_pid() -> int:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    return int(proc.stdout)  # exited and reaped: no process has this pid now (pids are not reused at once)


def test_remove_stale_temps_keeps_a_live_writers_files(tmp_path):
    from unipad.artifacts.checkpoint import atomic_path, remove_stale_temps

    dead = _dead_pid()
    names = {
        "dead": f".pretrained.pt.{dead}.k2x_9q.tmp",
        "dead_with_suffix": f".summary.json.{dead}.ab12cd.tmp.json",
        "legacy": ".last.ckpt.abc123.tmp",  # an older unipad's name, without the pid: stale
        "live": f".pretrained.pt.{os.getpid()}.zz99.tmp",
        "other": "notes.tmp",  # not an atomic writer's temp file
        "target": "pretrained.pt",
    }
    for name in names.values():
        (tmp_path / name).write_bytes(b"")
    assert remove_stale_temps(tmp_path, "last.ckpt") == [tmp_path / names["legacy"]]  # only that target's
    removed = remove_stale_temps(tmp_path)
    assert sorted(p.name for p in removed) == sorted([names["dead"], names["dead_with_suffix"]])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([names["live"], names["other"], names["target"]])
    with atomic_path(tmp_path / "metrics.json") as tmp:  # the writers name their pid
        assert tmp.name.startswith(f".metrics.json.{os.getpid()}.") and tmp.name.endswith(".tmp.json")
        tmp.write_text("{}")
        assert remove_stale_temps(tmp_path) == [] and tmp.exists()
    assert remove_stale_temps(tmp_path / "missing") == []


def test_every_reader_refuses_non_finite_weights_naming_file_part_and_keys(tmp_path):
    from unipad.callbacks.checkpointing import AtomicCheckpointIO
    from unipad.artifacts.saved import read_saved

    good = export_pretrained(tmp_path / "p.pt", {"lidar_encoder": _net(0)}, {"task": {}})
    payload = torch.load(good, weights_only=False)
    sd = payload["parts"]["lidar_encoder"]
    for k in ("0.weight", "0.bias", "1.weight", "2.weight"):
        sd[k] = sd[k].clone().fill_(float("nan"))
    bad = tmp_path / "bad.pt"
    torch.save(payload, bad)
    msg = "part 'lidar_encoder': non-finite weights (NaN/Inf) in ['0.weight', '0.bias', '1.weight'] and 1 more; " \
          "refusing to load them"
    with pytest.raises(ValueError) as e:
        load_pretrained(bad, {"lidar_encoder": _net(1)})
    assert str(e.value) == f"pretrained={bad}: {msg}"
    with pytest.raises(ValueError) as e:
        read_saved(bad)
    assert str(e.value) == f"ckpt={bad}: {msg}"
    ckpt = tmp_path / "last.ckpt"
    torch.save({"state_dict": {"w": torch.tensor([1.0, float("inf")]), "n": torch.tensor([3])},
                "unipad_config": {"task": {}}}, ckpt)
    for read in (AtomicCheckpointIO().load_checkpoint, read_saved):
        with pytest.raises(ValueError, match=r"^(ckpt_path|ckpt)=.*last\.ckpt: non-finite weights \(NaN/Inf\) in "
                                             r"\['w'\]; refusing to load them$"):
            read(ckpt)


def test_read_checkpoint_and_peek_name_the_file_and_read_no_weights(tmp_path):
    from unipad.artifacts.checkpoint import peek_checkpoint, read_checkpoint

    ckpt = tmp_path / "last.ckpt"
    atomic_torch_save({"state_dict": {"w": torch.ones(2)}, "global_step": 7, "unipad_config": {"task": {}}}, ckpt)
    assert read_checkpoint(ckpt)["global_step"] == 7 and torch.equal(read_checkpoint(ckpt)["state_dict"]["w"],
                                                                      torch.ones(2))
    assert peek_checkpoint(ckpt)["global_step"] == 7
    with pytest.raises(FileNotFoundError, match=r"^ckpt_path=.*nope\.ckpt: checkpoint file not found$"):
        read_checkpoint(tmp_path / "nope.ckpt")
    assert peek_checkpoint(tmp_path / "nope.ckpt") == {}
    broken = tmp_path / "broken.ckpt"
    broken.write_bytes(ckpt.read_bytes()[:40])
    with pytest.raises(ValueError, match=r"^ckpt=.*broken\.ckpt: cannot read the checkpoint \(RuntimeError: "):
        read_checkpoint(broken, "ckpt")
    assert peek_checkpoint(broken) == {}
    atomic_torch_save({"parts": {}}, tmp_path / "p.pt")
    with pytest.raises(ValueError, match=r"p\.pt: not a Lightning checkpoint \(no 'state_dict'\)$"):
        read_checkpoint(tmp_path / "p.pt")


def test_every_torch_file_of_a_run_is_read_and_written_in_artifacts():
    """One reader and one writer per artifact: no module of the package (callbacks included) calls torch.load or
    torch.save itself, outside unipad/artifacts/."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    # to be emptied: StageExport.exported_step is unipad.artifacts.export.exported_step
    pending: set[str] = set()  # files that still read or write a run artifact themselves
    call = re.compile(r"\btorch\.(load|save)\(")
    found = []
    for path in sorted([*(root / "unipad").rglob("*.py"), *(root / "callbacks").rglob("*.py")]):
        rel = path.relative_to(root).as_posix()
        if rel.startswith("unipad/artifacts/") or rel in pending:
            continue
        found += [f"{rel}:{i} {m[0]}" for i, line in enumerate(path.read_text().splitlines(), 1)
                  for m in call.finditer(line)]
    assert not found, found


def test_a_torch_save_that_runs_out_of_space_is_an_enospc_naming_the_file(tmp_path, monkeypatch):
    import errno
    import shutil
    from collections import namedtuple

    import torch

    from unipad.artifacts import checkpoint

    def failing_save(obj, f):
        f.write(b"partial")
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598")  # torch's text

    monkeypatch.setattr(torch, "save", failing_save)
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10 << 20, 10 << 20, 0))  # the disk is full
    with pytest.raises(OSError) as err:
        checkpoint.atomic_torch_save({"w": 1}, tmp_path / "x.pt")
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(tmp_path / "x.pt")
    assert list(tmp_path.iterdir()) == []  # the temp file is gone, nothing renamed into place
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10 << 30, 0, 10 << 30))  # space left: torch's own error
    with pytest.raises(RuntimeError, match="inline_container"):
        checkpoint.atomic_torch_save({"w": 1}, tmp_path / "x.pt")
