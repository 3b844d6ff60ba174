"""What a resume recomposes: the run folder's command line (unipad.app.resume_args) and the lr schedule's total
(unipad.tasks.schedules.planned_total_steps / retarget)."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from omegaconf import OmegaConf

from unipad.app.resume_args import merge_overrides, resume_argv
from unipad.tasks.schedules import one_cycle, planned_total_steps, retarget, schedule_total, warmup_cosine

STORED = ["preset=test", "task=detection", "paths.run_dir=/old/run", "resume=auto", "ckpt_path=/old/x.ckpt",
          "+callbacks.order.path=a", "data.frames_per_scene=3"]


def test_given_overrides_win_and_the_folder_and_resume_are_the_new_commands():
    given = ["resume=auto", "paths.run_dir=RUN", "hydra.run.dir=RUN", "data.frames_per_scene=5",
             "callbacks.order.path=b"]
    assert merge_overrides(STORED, given) == [
        "preset=test", "task=detection",  # kept; the stored run folder, resume and ckpt_path are dropped
        "resume=auto", "paths.run_dir=RUN", "hydra.run.dir=RUN", "data.frames_per_scene=5",
        "+callbacks.order.path=b",  # an addition in the stored line stays one
    ]
    assert merge_overrides(STORED, ["~callbacks.order.path"]) == ["preset=test", "task=detection",
                                                                 "data.frames_per_scene=3"]


def run_path(tmp_path: Path) -> Path:
    return tmp_path / "run"


def _run_folder(tmp_path: Path, line: list[str] | None, ckpt_config: dict | None = None) -> Path:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"seed": 0, **({"command_line": line} if line else {})}))
    if ckpt_config is not None:
        torch.save({"global_step": 4, "unipad_config": ckpt_config}, run / "checkpoints" / "last.ckpt")
    return run


def _compose(calls: list):
    """A stand-in for composing conf/train.yaml: the model is neck.out_channels (8 unless set)."""
    def compose(overrides: list[str]):
        calls.append(list(overrides))
        values = dict(o.lstrip("+").split("=", 1) for o in overrides)
        return OmegaConf.create({"neck": {"out_channels": int(values.get("neck.out_channels", 8))}, "task": {"_target_": "T"},
                                 "paths": {"run_dir": values["paths.run_dir"]}, "ckpt_path": None,
                                 "callbacks": {"checkpoint": {"dirpath": values["paths.run_dir"] + "/checkpoints"}}})
    return compose


def test_resume_argv_recomposes_the_stored_command_line(tmp_path, capsys):
    run = _run_folder(tmp_path, ["preset=test", "neck.out_channels=8", f"paths.run_dir={run_path(tmp_path)}"],
                      {"neck": {"out_channels": 8}, "task": {"_target_": "T"}})
    calls: list = []
    argv = ["--cfg", "job", "resume=auto", f"hydra.run.dir={run}", "trainer.max_epochs=24"]
    out = resume_argv(argv, Path("conf"), _compose(calls))
    assert out == ["--cfg", "job", "preset=test", "neck.out_channels=8", "resume=auto", f"hydra.run.dir={run}",
                   "trainer.max_epochs=24"]
    assert calls == [["preset=test", "neck.out_channels=8", "resume=auto", "trainer.max_epochs=24",
                      f"paths.run_dir={run}"]]  # one composition for the model check; hydra.* left to Hydra
    assert "python train.py preset=test neck.out_channels=8 resume=auto" in capsys.readouterr().out
    # nothing to recompose: no resume, a multirun, a folder without config.yaml
    for other in (["trainer.max_epochs=2", f"paths.run_dir={run}"], ["-m", "resume=auto", f"paths.run_dir={run}"],
                  ["resume=auto", f"paths.run_dir={tmp_path / 'new'}"]):
        assert resume_argv(other, Path("conf"), _compose([])) == other


def test_a_model_change_is_refused_with_the_command_that_resumes(tmp_path):
    run = _run_folder(tmp_path, ["preset=test", f"paths.run_dir={run_path(tmp_path)}"], {"neck": {"out_channels": 8}, "task": {"_target_": "T"}})
    before = sorted((p.name, p.stat().st_mtime_ns) for p in run.rglob("*"))
    argv = ["resume=auto", f"paths.run_dir={run}", f"hydra.run.dir={run}", "neck.out_channels=16", "trainer.max_steps=9"]
    with pytest.raises(ValueError) as e:
        resume_argv(argv, Path("conf"), _compose([]))
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("resume: neck.out_channels=16 would change the model of")
    assert "neck.out_channels: 8 -> 16" in msg
    assert f"python train.py resume=auto paths.run_dir={run} hydra.run.dir={run} trainer.max_steps=9 " in msg
    assert sorted((p.name, p.stat().st_mtime_ns) for p in run.rglob("*")) == before  # nothing touched
    # the stored line itself no longer composes the checkpoint's model: the config files changed
    run2 = _run_folder(tmp_path / "b", ["preset=test"], {"neck": {"out_channels": 4}, "task": {"_target_": "T"}})
    with pytest.raises(ValueError, match="the config files changed since it was trained"):
        resume_argv(["resume=auto", f"paths.run_dir={run2}"], Path("conf"), _compose([]))


def test_an_unreadable_run_config_is_named(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("command_line: [a\n")
    with pytest.raises(ValueError, match=r"run/config.yaml: unreadable run config"):
        resume_argv(["resume=auto", f"paths.run_dir={run}"], Path("conf"), _compose([]))


def _trainer(step, epoch, batches, max_epochs=3, max_steps=-1):
    return SimpleNamespace(
        global_step=step, current_epoch=epoch, num_training_batches=batches, max_epochs=max_epochs,
        max_steps=max_steps, accumulate_grad_batches=1, estimated_stepping_batches=batches * max_epochs)


@pytest.mark.parametrize("case, total", [
    # (global step, epoch and index of the first batch the resumed fit trains, batches per epoch now) -> steps
    # Lightning runs to the end (measured on preset=test runs resumed with another data.frames_per_scene or at an
    # epoch end, max_epochs=3)
    ((0, 0, None, 4), 12),  # a fresh run: the estimate
    ((5, 1, 1, 2), 8),      # 4 -> 2 batches per epoch, mid-epoch: 1 left in it, then 1 epoch
    ((7, 1, 0, 2), 11),     # the position was past the new epoch's end: Lightning runs that epoch again
    ((4, 1, 0, 2), 8),      # an epoch-end checkpoint Lightning trains again (its epoch not closed)
    ((6, 2, 0, 3), 9),      # the end of an epoch that validated (every 2 epochs): Lightning goes on with the next
    ((2, 1, 2, 4), 8),      # 2 -> 4 batches per epoch at an epoch end
    ((6, 1, 2, 3), 10),
])
def test_planned_total_steps_after_a_resume_with_other_data(case, total):
    step, epoch, batch_idx, batches = case
    assert planned_total_steps(_trainer(step, epoch, batches), batch_idx) == total
    assert planned_total_steps(_trainer(step, epoch, batches, max_steps=7), batch_idx) == min(total, 7)


def _stepped(sched, n):
    for _ in range(n):
        sched.optimizer.step()
        sched.step()
    return sched


@pytest.mark.parametrize("make", [lambda o, total_steps: one_cycle(o, total_steps, max_lr=1e-3),
                                  lambda o, total_steps: warmup_cosine(o, total_steps, warmup_steps=3)])
def test_a_restored_schedule_rebuilt_for_the_real_total_ends_there(make):
    def fresh():
        opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1e-4)
        return make(opt, total_steps=12)

    saved = _stepped(fresh(), 5)
    restored = fresh()
    restored.optimizer.load_state_dict(saved.optimizer.state_dict())
    restored.load_state_dict(saved.state_dict())  # what a resume restores: the old total comes back with it
    assert schedule_total(restored) == 12
    retarget(restored, make, 8)
    assert schedule_total(restored) == 8 and restored.last_epoch == 5
    _stepped(restored, 3)  # to the new end without "Tried to step 9 times"
    ref = _stepped(make(torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1e-4), total_steps=8), 8)
    assert restored.get_last_lr() == pytest.approx(ref.get_last_lr(), rel=1e-6)


def test_past_the_end_of_a_one_cycle_schedule_the_rate_is_held():
    from unipad.tasks.base import TaskBase

    sched = _stepped(one_cycle(torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1e-4), 4), 4)
    last = sched.get_last_lr()
    TaskBase().lr_scheduler_step(sched, None)  # OneCycleLR.step() itself raises here
    assert sched.last_epoch == 4 and sched.get_last_lr() == last


def test_paths_run_dir_alone_also_names_hydras_folder():
    from unipad.app.resume_args import run_dir_argv

    assert run_dir_argv(["preset=test", "paths.run_dir=/r"]) == ["preset=test", "paths.run_dir=/r", "hydra.run.dir=/r"]
    assert run_dir_argv(["paths.run_dir=/r", "hydra.run.dir=/h"]) == ["paths.run_dir=/r", "hydra.run.dir=/h"]
    assert run_dir_argv(["-m", "paths.run_dir=/r"]) == ["-m", "paths.run_dir=/r"]  # a sweep's jobs: Hydra's folders


def test_a_run_folder_that_cannot_be_made_is_refused_before_hydra(tmp_path, monkeypatch):
    import os

    import pytest

    from unipad.app import resume_args
    from unipad.artifacts import places

    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match=r"^hydra.run.dir=.*/file/run: .*/file is a file, not a folder; expected"):
        resume_args.run_dir_argv(["preset=test", f"hydra.run.dir={tmp_path / 'file' / 'run'}"])
    monkeypatch.setattr(os, "access", lambda p, mode: False)  # as a read-only mount answers, for root too
    monkeypatch.setattr(places, "_read_only_mount", lambda p: True)
    with pytest.raises(ValueError, match=r"^paths.run_dir=.*/new/run: .* is a read-only file system; expected"):
        resume_args.run_dir_argv([f"paths.run_dir={tmp_path / 'new' / 'run'}"])
    assert not (tmp_path / "new").exists()  # nothing is created by the check
    monkeypatch.undo()
    assert resume_args.run_dir_argv([f"paths.run_dir={tmp_path / 'ok'}"])[-1] == f"hydra.run.dir={tmp_path / 'ok'}"


def test_a_place_whose_mkdir_refuses_is_one_line_naming_the_key(tmp_path, monkeypatch):
    """Root on /sys: os.access says writable but mkdir answers EPERM (Hydra's traceback before); the check's probe
    folder is removed when the place takes it."""
    import errno
    import os

    import pytest

    from unipad.app import resume_args

    resume_args.run_dir_argv([f"hydra.run.dir={tmp_path / 'a' / 'run'}"])
    assert list(tmp_path.iterdir()) == []  # the probe left nothing

    def refuse(path, *args, **kwargs):
        raise PermissionError(errno.EPERM, os.strerror(errno.EPERM), str(path))

    monkeypatch.setattr(os, "mkdir", refuse)
    with pytest.raises(ValueError) as e:
        resume_args.run_dir_argv(["preset=test", f"hydra.run.dir={tmp_path / 'a' / 'run'}"])
    assert str(e.value) == (f"hydra.run.dir={tmp_path / 'a' / 'run'}: {tmp_path} refuses new folders (Operation not "
                            "permitted); expected a writable folder")


def test_a_storage_error_is_one_line_naming_the_file():
    import errno

    from unipad.errors import storage_error

    line = storage_error(OSError(errno.EROFS, "Read-only file system", "/x/out"))
    assert line == "Read-only file system writing /x/out: stopped; no file is half-written"
    assert storage_error(OSError(errno.EACCES, "denied", "/x")) is None and storage_error(ValueError("v")) is None
