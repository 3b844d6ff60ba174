"""Exact resume after SIGKILL, and atomic checkpoint writes."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import lightning as L
import pytest
import torch

from unipad.callbacks.checkpointing import AtomicCheckpointIO

# The helper callbacks below are imported by the `python train.py` subprocesses: this module must
# not import tests.conftest at import time (it sets torch's thread count, which changes float sums).
ROOT = Path(__file__).resolve().parents[2]


class RecordOrder(L.Callback):
    """Test helper: append (global step, scene, frame) of every finished training batch to a JSON-lines file."""

    def __init__(self, path: str):
        self.path = path

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        frames = [[m["scene"], int(m["frame"])] for m in batch.meta]
        with open(self.path, "a") as f:
            f.write(json.dumps({"step": trainer.global_step, "frames": frames}) + "\n")


class StallAt(L.Callback):
    """Test helper: at the start of the batch after step ``step`` (its checkpoint is written), mark and hang."""

    def __init__(self, step: int, marker: str):
        self.step, self.marker = int(step), marker

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            Path(self.marker).write_text(str(trainer.global_step))
            time.sleep(600)


# 3 frames per epoch, 5 steps: the kill after step 4 is one batch into the second (reshuffled) epoch
COMMON = [
    "preset=test", "logger=none", "callbacks.render_maps=null", "validate_before_fit=false",
    "data.frames_per_scene=3", "trainer.max_steps=5", "trainer.max_epochs=10", "checkpoint_every_n_steps=1",
    "trainer.deterministic=true", "threads=1", "trainer.enable_progress_bar=false",
]


def _order_override(path: Path) -> list[str]:
    return [f"+callbacks.order._target_={__name__}.RecordOrder", f"+callbacks.order.path={path}"]


def _cli(args: list[str], **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "train.py", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _order(path: Path) -> list[tuple[int, list]]:
    return [(r["step"], r["frames"]) for r in map(json.loads, path.read_text().splitlines())]


@pytest.mark.slow
def test_sigkill_then_resume_auto_is_bit_identical(tmp_path):
    from tests.conftest import compose_config
    from unipad.app.run import train

    # uninterrupted reference, in-process
    ref_dir = tmp_path / "ref"
    train(compose_config([*COMMON, *_order_override(tmp_path / "ref_order.jsonl")], run_dir=ref_dir))

    # the same config on the command line, killed (SIGKILL) once the step-4 checkpoint is on disk
    run_dir, marker = tmp_path / "run", tmp_path / "stalled"
    order = tmp_path / "run_order.jsonl"
    same = [*COMMON, *_order_override(order), f"hydra.run.dir={run_dir}"]
    proc = _cli([*same, f"+callbacks.stall._target_={__name__}.StallAt", "+callbacks.stall.step=4",
                 f"+callbacks.stall.marker={marker}"])
    deadline = time.time() + 240
    while not marker.exists():
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.time() < deadline, "the run never reached step 4"
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    last = run_dir / "checkpoints" / "last.ckpt"
    assert torch.load(last, weights_only=False)["global_step"] == 4
    assert not (run_dir / "pretrained.pt").exists()

    # resume: same run folder + resume=auto (in-process, as `python train.py ... resume=auto` would)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train(compose_config([*COMMON, *_order_override(order), "resume=auto"], run_dir=run_dir))
    # Lightning's warning for a loader it cannot fast-forward must not appear
    assert not [w for w in caught if "not resumable" in str(w.message)]

    # same data order (the resumed epoch continues mid-way with the same permutation) ...
    ref_order, run_order = _order(tmp_path / "ref_order.jsonl"), _order(order)
    assert [s for s, _ in ref_order] == [1, 2, 3, 4, 5]
    assert run_order == ref_order
    # ... and bit-identical weights and optimizer state
    a = torch.load(ref_dir / "checkpoints" / "last.ckpt", weights_only=False)
    b = torch.load(last, weights_only=False)
    assert a["global_step"] == b["global_step"] == 5
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    for sa, sb in zip(a["optimizer_states"][0]["state"].values(), b["optimizer_states"][0]["state"].values()):
        for k in sa:
            assert torch.equal(sa[k], sb[k]), k
    assert a["lr_schedulers"][0]["last_epoch"] == b["lr_schedulers"][0]["last_epoch"] == 5
    pa, pb = torch.load(ref_dir / "pretrained.pt", weights_only=False), torch.load(run_dir / "pretrained.pt",
                                                                                   weights_only=False)
    for part in pa["parts"]:
        for k, v in pa["parts"][part].items():
            assert torch.equal(v, pb["parts"][part][k]), (part, k)


# ----- atomic checkpoint writes ----------------------------------------------------------------
def _ckpt(value: float) -> dict:
    return {"state_dict": {"w": torch.full((4,), value)}, "global_step": int(value)}


def test_failed_write_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    io, path = AtomicCheckpointIO(), tmp_path / "checkpoints" / "last.ckpt"
    io.save_checkpoint(_ckpt(1.0), path)

    real_save = torch.save

    def dying_save(obj, f, *args, **kwargs):  # writes half a checkpoint, then the "process dies"
        real_save(obj, f, *args, **kwargs)
        f.truncate(f.tell() // 2)
        raise OSError("No space left on device")

    monkeypatch.setattr(torch, "save", dying_save)
    with pytest.raises(OSError, match="No space left"):
        io.save_checkpoint(_ckpt(2.0), path)
    monkeypatch.setattr(torch, "save", real_save)
    assert torch.equal(io.load_checkpoint(path)["state_dict"]["w"], torch.full((4,), 1.0))
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.ckpt"]  # no temp file left behind
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not the temp file's 0600


def test_stale_temp_files_are_removed_and_nonfinite_weights_refused(tmp_path):
    io, path = AtomicCheckpointIO(), tmp_path / "last.ckpt"
    io.save_checkpoint(_ckpt(1.0), path)
    stale = tmp_path / ".last.ckpt.abc123.tmp"  # what a SIGKILL in the middle of a save leaves
    stale.write_bytes(b"PK\x03\x04 half")
    io.save_checkpoint(_ckpt(2.0), path)
    assert not stale.exists()
    bad = _ckpt(3.0)
    bad["state_dict"]["w"][1] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite weights in \['w'\]; refusing to write"):
        io.save_checkpoint(bad, path)
    assert io.load_checkpoint(path)["global_step"] == 2


def test_truncated_checkpoint_is_a_one_line_error(tmp_path):
    io, path = AtomicCheckpointIO(), tmp_path / "last.ckpt"
    io.save_checkpoint(_ckpt(1.0), path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"^ckpt_path=.*last\.ckpt: cannot read the checkpoint") as e:
        io.load_checkpoint(path)
    assert "\n" not in str(e.value)
    with pytest.raises(FileNotFoundError, match="checkpoint file not found"):
        io.load_checkpoint(tmp_path / "nope.ckpt")


# ----- the resumable train loader ----------------------------------------------------------------
def _take(loader, n):
    it = iter(loader)
    return [next(it).tolist() for _ in range(n)]


def test_loader_state_continues_mid_epoch_and_rolls_over():
    from unipad.data.samplers import ResumableDataLoader

    data = list(range(10))
    a = ResumableDataLoader(data, batch_size=3, seed=7)
    full = [b.tolist() for b in a]  # epoch 0: 4 batches (3, 3, 3, 1)
    assert sorted(i for b in full for i in b) == data and full != [[0, 1, 2], [3, 4, 5], [6, 7, 8], [9]]
    b = ResumableDataLoader(data, batch_size=3, seed=7)
    assert _take(b, 2) == full[:2]
    state = b.state_dict()
    assert state == {"version": 1, "epoch": 0, "batches": 2, "batch_size": 3, "seed": 7, "shuffle": True}
    c = ResumableDataLoader(data, batch_size=3, seed=7)
    c.load_state_dict(state)
    assert [x.tolist() for x in c] == full[2:]  # the rest of epoch 0, nothing repeated
    assert c.state_dict()["batches"] == 4
    d = ResumableDataLoader(data, batch_size=3, seed=7)
    d.load_state_dict(c.state_dict())  # a finished epoch continues with the next one
    a.sampler.set_epoch(1)
    assert [x.tolist() for x in d] == [x.tolist() for x in a] != full
    with pytest.raises(ValueError, match="had seed=7, this run has 8"):
        ResumableDataLoader(data, batch_size=3, seed=8).load_state_dict(state)


def test_sampler_shards_one_permutation_over_ranks():
    from unipad.data.samplers import EpochShuffleSampler

    ranks = [list(EpochShuffleSampler(7, seed=3, num_replicas=2, rank=r)) for r in (0, 1)]
    assert len(ranks[0]) == len(ranks[1]) == 4  # padded by wrapping, as DistributedSampler does
    assert set(ranks[0]) | set(ranks[1]) == set(range(7)) and len(set(ranks[0]) & set(ranks[1])) <= 1
    s = EpochShuffleSampler(7, seed=3, num_replicas=2, rank=1, with_epoch=True)
    s.set_epoch(2)
    s.skip_next(1)
    assert list(s) == [(i, 2) for i in EpochShuffleSampler(7, seed=3, num_replicas=2, rank=1).epoch_order(2)[1::2][1:]]


class LatestAt(L.Callback):
    """Test helper: the global step stored in last.ckpt at the start of every training batch."""

    def __init__(self, path: Path):
        self.path, self.seen = path, {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.seen[trainer.global_step] = (torch.load(self.path, weights_only=False)["global_step"]
                                          if self.path.is_file() else None)


def test_latest_checkpoint_at_epoch_ends_every_k_steps_and_the_end(tmp_path, monkeypatch):
    from tests.conftest import add_trainer_callback, compose_config
    from unipad.app import run

    probe = LatestAt(tmp_path / "run" / "checkpoints" / "last.ckpt")
    add_trainer_callback(monkeypatch, probe)
    overrides = [o for o in COMMON if not o.startswith("checkpoint_every_n_steps")]
    run.train(compose_config([*overrides, "checkpoint_every_n_steps=2", "trainer.max_steps=7"], run_dir=tmp_path / "run"))
    # 3 batches per epoch: epoch ends after steps 3 and 6, every 2 steps, and the end (7)
    assert probe.seen == {0: None, 1: None, 2: 2, 3: 3, 4: 4, 5: 4, 6: 6}
    assert torch.load(probe.path, weights_only=False)["global_step"] == 7


def test_resume_with_a_larger_budget_extends_the_schedule_and_keeps_the_csv_rows(tmp_path, caplog):
    """A finished 1-epoch run resumed with trainer.max_epochs=2: the one-cycle schedule is rebuilt for 4 steps
    (it raised "Tried to step 3 times" before), training continues to step 4, metrics.csv keeps its rows."""
    import csv

    from tests.conftest import compose_config
    from unipad.app.run import train

    over = ["preset=test", "logger=csv", "callbacks.render_maps=null", "trainer.max_steps=-1"]
    run = tmp_path / "run"
    train(compose_config(over, run_dir=run))
    path = run / "csv" / "metrics.csv"
    before = list(csv.DictReader(path.open()))
    with caplog.at_level("INFO", logger="unipad"):
        train(compose_config([*over, "resume=auto", "trainer.max_epochs=2"], run_dir=run))
    assert "rebuilt for 4 (continuing at step 2)" in caplog.text
    history = json.loads((run / "metrics.json").read_text())["history"]
    assert history[-1]["step"] == 4 and history[-1]["epoch"] == 1
    after = list(csv.DictReader(path.open()))
    assert len(after) > len(before)
    steps = {r["step"] for r in after if r.get("train/loss")}
    assert {"0", "1", "2", "3"} <= steps  # the rows of both runs
    for old, new in zip(before, after):  # the old rows, unchanged
        assert {k: v for k, v in new.items() if k in old} == old


class CopyAt(L.Callback):
    """Test helper: copy the latest checkpoint to ``target`` at the start of the batch after ``step``."""

    def __init__(self, source: Path, target: Path, step: int):
        self.source, self.target, self.step = source, target, int(step)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step and not self.target.exists():
            self.target.write_bytes(self.source.read_bytes())


class LoggingStep(L.Callback):
    """Test helper: (global step, Lightning's logging step) at the start of every training batch."""

    def __init__(self):
        self.seen: list[tuple[int, int]] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.seen.append((trainer.global_step, trainer.fit_loop.epoch_loop._batches_that_stepped))


def test_resume_from_an_epoch_end_checkpoint_with_a_step_budget_is_exact(tmp_path, monkeypatch):
    """last.ckpt written at an epoch end, resumed with max_steps set: the next epoch is trained (Lightning alone
    counted the finished epoch twice and skipped one), the weights equal those of the uninterrupted run and rows
    are logged at their own step (Lightning alone logged every later row one step late)."""
    from tests.conftest import add_trainer_callback, compose_config
    from unipad.app import run

    over = [o for o in COMMON if not o.startswith("checkpoint_every_n_steps")] + ["checkpoint_every_n_steps=0"]
    first, second = tmp_path / "first", tmp_path / "second"
    epoch_end = tmp_path / "epoch_end.ckpt"
    add_trainer_callback(monkeypatch, CopyAt(first / "checkpoints" / "last.ckpt", epoch_end, step=3))
    run.train(compose_config(over, run_dir=first))
    monkeypatch.undo()
    saved = torch.load(epoch_end, weights_only=False)
    assert saved["global_step"] == 3 and saved["loops"]["fit_loop"]["epoch_progress"]["total"]["completed"] == 0
    (second / "checkpoints").mkdir(parents=True)
    (second / "checkpoints" / "last.ckpt").write_bytes(epoch_end.read_bytes())
    steps = LoggingStep()
    add_trainer_callback(monkeypatch, steps)
    run.train(compose_config([*over, "resume=auto"], run_dir=second))
    assert steps.seen == [(3, 3), (4, 4)]
    a = torch.load(first / "checkpoints" / "last.ckpt", weights_only=False)
    b = torch.load(second / "checkpoints" / "last.ckpt", weights_only=False)
    assert (a["global_step"], a["epoch"]) == (b["global_step"], b["epoch"]) == (5, 1)
    for k, v in a["state_dict"].items():
        assert torch.equal(v, b["state_dict"][k]), k


def test_a_run_stopped_by_max_steps_at_an_epoch_end_extends(tmp_path, caplog):
    """preset=test stops by max_steps=2 at the last batch of epoch 0; the same budget again trains nothing (and
    says how to evaluate or extend); max_steps=4 max_epochs=2 trains epoch 1."""
    from tests.conftest import compose_config
    from unipad.app.run import train

    over = ["preset=test", "logger=none", "callbacks.render_maps=null"]
    run = tmp_path / "run"
    train(compose_config(over, run_dir=run))
    with caplog.at_level("WARNING", logger="unipad"):
        train(compose_config([*over, "resume=auto"], run_dir=run))
    assert "had already reached the step / epoch budget: nothing was trained" in caplog.text
    assert "python eval.py ckpt=" in caplog.text
    assert json.loads((run / "summary.json").read_text())["end"]  # the finished run's numbers are kept
    train(compose_config([*over, "resume=auto", "trainer.max_steps=4", "trainer.max_epochs=2"], run_dir=run))
    history = json.loads((run / "metrics.json").read_text())["history"]
    assert [(r["epoch"], r["step"]) for r in history][-2:] == [(0, 2), (1, 4)]


def test_close_finished_epoch_marks_only_an_epoch_end_state():
    from unipad.callbacks.checkpointing import close_finished_epoch

    def state(processed, completed, batch, last):
        ep = {"ready": 1, "started": 1, "processed": processed, "completed": completed}
        bp = {"ready": batch, "started": batch, "processed": batch, "completed": batch}
        return {"epoch_progress": {"total": dict(ep), "current": dict(ep)},
                "epoch_loop.batch_progress": {"total": dict(bp), "current": dict(bp), "is_last_batch": last},
                "epoch_loop.scheduler_progress": {"total": {"ready": batch, "completed": batch},
                                                  "current": {"ready": batch, "completed": batch}}}

    end = state(1, 0, 3, True)
    assert close_finished_epoch(end)
    assert end["epoch_progress"]["total"]["completed"] == end["epoch_progress"]["current"]["completed"] == 1
    assert set(end["epoch_loop.batch_progress"]["current"].values()) == {0}
    assert end["epoch_loop.batch_progress"]["total"]["completed"] == 3  # totals kept
    assert end["epoch_loop.scheduler_progress"]["current"] == {"ready": 0, "completed": 0}
    assert end["epoch_loop.batch_progress"]["is_last_batch"] is False
    for other in (state(0, 0, 2, False), state(1, 1, 3, True), state(0, 0, 3, True)):  # mid-epoch, closed, at last
        before = json.dumps(other)
        assert not close_finished_epoch(other) and json.dumps(other) == before


@pytest.mark.slow
def test_resume_from_an_epoch_end_checkpoint_with_an_epoch_budget_is_exact(tmp_path, monkeypatch, caplog):
    """The same with an epoch budget (max_steps=-1, as the camera fine-tunes run): the schedule is planned for the
    steps the resumed fit really makes (the finished epoch is not trained again), so the weights equal those of the
    uninterrupted run. Validation every 2 epochs, the checkpoint at the end of a validated epoch (step 4 of 6)."""
    from tests.conftest import add_trainer_callback, compose_config
    from unipad.app import run

    over = [o for o in COMMON if not o.startswith(("checkpoint_every_n_steps", "trainer.max_", "data.frames"))] + [
        "checkpoint_every_n_steps=0", "trainer.max_steps=-1", "trainer.max_epochs=3", "trainer.check_val_every_n_epoch=2",
        "data.frames_per_scene=2"]
    first, second = tmp_path / "first", tmp_path / "second"
    epoch_end = tmp_path / "epoch_end.ckpt"
    add_trainer_callback(monkeypatch, CopyAt(first / "checkpoints" / "last.ckpt", epoch_end, step=4))
    run.train(compose_config(over, run_dir=first))
    monkeypatch.undo()
    (second / "checkpoints").mkdir(parents=True)
    (second / "checkpoints" / "last.ckpt").write_bytes(epoch_end.read_bytes())
    with caplog.at_level("INFO", logger="unipad"):
        run.train(compose_config([*over, "resume=auto"], run_dir=second))
    assert "the lr schedule was built for" not in caplog.text  # the same 6 steps: nothing to rebuild
    a = torch.load(first / "checkpoints" / "last.ckpt", weights_only=False)
    b = torch.load(second / "checkpoints" / "last.ckpt", weights_only=False)
    assert (a["global_step"], a["epoch"]) == (b["global_step"], b["epoch"]) and a["global_step"] == 6
    for k, v in a["state_dict"].items():
        assert torch.equal(v, b["state_dict"][k]), k
