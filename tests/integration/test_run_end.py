"""The end of a run: a kill between the final ``last.ckpt`` and the export, SIGTERM / SIGINT, non-finite files.

Every interrupted run goes through the real ``train.py`` in a subprocess and is compared with one uninterrupted
run of the same config (3 steps, the third the last batch of epoch 0): ``resume=auto`` must finish to the same
weights (``torch.equal``) and write what the stopped run lacked.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import lightning as L
import pytest
import torch

# The helper callbacks below are imported by the `python train.py` subprocesses: this module must not import
# tests.conftest at import time (it sets torch's thread count, which changes float sums).
ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow

# 3 frames per epoch, 3 steps, checkpoints only at epoch ends (so a step-1 checkpoint comes from the interruption)
COMMON = [
    "preset=test", "logger=none", "callbacks.render_maps=null", "validate_before_fit=false",
    "data.frames_per_scene=3", "trainer.max_steps=3", "trainer.max_epochs=10", "checkpoint_every_n_steps=0",
    "trainer.deterministic=true", "threads=1", "trainer.enable_progress_bar=false",
]


class DieInExport(L.Callback):
    """Test helper: the export's write starts (its temp file is created, 0 bytes) and the process is SIGKILLed,
    i.e. after the final ``last.ckpt``, as a kill or a full disk at the very end of a run."""

    def on_train_start(self, trainer, pl_module):
        from unipad.artifacts import checkpoint

        def dying_save(obj, path):
            path = Path(path)
            tempfile.mkstemp(prefix=checkpoint._temp_prefix(path), suffix=".tmp", dir=path.parent)
            os.kill(os.getpid(), signal.SIGKILL)

        checkpoint.atomic_torch_save = dying_save  # what export_pretrained calls; last.ckpt has its own reference


class DiskFullInExport(L.Callback):
    """Test helper: the disk is full when the export is written (after the final ``last.ckpt``): the write raises
    what ``atomic_torch_save`` raises on a full disk, ``OSError(ENOSPC)`` naming the file, its temp file removed."""

    def on_train_start(self, trainer, pl_module):
        import errno

        from unipad.artifacts import checkpoint

        def full_disk(obj, path):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

        checkpoint.atomic_torch_save = full_disk


class WaitAfterStep(L.Callback):
    """Test helper: after step ``step`` (before the run's own end-of-batch hooks), write ``marker`` and wait (at
    most 120 s) until ``go`` exists: the test sends its signal in between."""

    def __init__(self, step: int, marker: str, go: str):
        self.step, self.marker, self.go = int(step), Path(marker), Path(go)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step != self.step:
            return
        self.marker.write_text(str(trainer.global_step))
        deadline = time.time() + 120
        while not self.go.exists() and time.time() < deadline:
            time.sleep(0.05)


class SignalAfterStep(L.Callback):
    """Test helper: send ``signum`` to this process after step ``step`` (before the run's own end-of-batch hooks)."""

    def __init__(self, step: int, signum: int):
        self.step, self.signum = int(step), int(signum)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.step:
            os.kill(os.getpid(), self.signum)


def _resume_in_process(run: Path) -> None:
    """``python train.py <COMMON> resume=auto`` in this process (as test_resume.py does; no interpreter start-up)."""
    from tests.conftest import compose_config
    from unipad.app.run import guarded_train

    guarded_train(compose_config([*COMMON, "resume=auto"], run_dir=run))


def _train_cli(args: list[str], run: Path, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "train.py", *COMMON, *args, f"hydra.run.dir={run}",
                             f"paths.run_dir={run}"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _finish(proc: subprocess.Popen, timeout: float = 240) -> tuple[int, str]:
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted run folder (in-process, as `python train.py` with the same overrides)."""
    from tests.conftest import compose_config
    from unipad.app.run import train

    run = tmp_path_factory.mktemp("reference") / "run"
    train(compose_config(COMMON, run_dir=run))
    return run


def _parts(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=False)["parts"]


def _assert_same_export(a: Path, b: Path) -> None:
    pa, pb = _parts(a), _parts(b)
    assert pa.keys() == pb.keys()
    for part, sd in pa.items():
        assert sd.keys() == pb[part].keys(), part
        for k, v in sd.items():
            assert torch.equal(v, pb[part][k]), (part, k)


def _assert_same_weights(a: Path, b: Path) -> None:
    sa = torch.load(a, map_location="cpu", weights_only=False)
    sb = torch.load(b, map_location="cpu", weights_only=False)
    assert sa["global_step"] == sb["global_step"]
    assert sa["state_dict"].keys() == sb["state_dict"].keys()
    for k, v in sa["state_dict"].items():
        assert torch.equal(v, sb["state_dict"][k]), k


def test_killed_between_last_ckpt_and_export_then_resume_writes_the_export(reference, tmp_path):
    run = tmp_path / "run"
    code, err = _finish(_train_cli([f"+callbacks.die._target_={__name__}.DieInExport"], run))
    assert code == -signal.SIGKILL, err[-3000:]
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)["global_step"] == 3
    assert not (run / "pretrained.pt").exists() and not (run / "summary.json").exists()
    dead = list(run.glob(".pretrained.pt.*.tmp"))  # the 0-byte temp file of the killed writer
    assert len(dead) == 1 and dead[0].stat().st_size == 0
    live = run / f".pretrained.pt.{os.getpid()}.abc123.tmp"  # a writer that still runs (this test): kept
    live.write_bytes(b"")

    _resume_in_process(run)
    _assert_same_export(reference / "pretrained.pt", run / "pretrained.pt")
    meta = torch.load(run / "pretrained.pt", weights_only=False)["metrics"]
    assert meta["global_step"] == 3 and "val/loss" in meta
    assert (run / "summary.json").is_file() and "val/loss" in (run / "summary.json").read_text()
    assert not dead[0].exists() and live.exists()
    live.unlink()
    _assert_same_weights(reference / "checkpoints" / "last.ckpt", run / "checkpoints" / "last.ckpt")


def test_a_full_disk_at_the_export_is_one_line_and_resume_writes_it(reference, tmp_path):
    run = tmp_path / "run"
    code, err = _finish(_train_cli([f"+callbacks.full._target_={__name__}.DiskFullInExport"], run))
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err[-3000:]
    assert lines[0] == (f"error: No space left on device writing {run / 'pretrained.pt'}: stopped; no file "
                        "is half-written (free space or give a writable place, then resume with resume=auto)")
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)["global_step"] == 3
    assert not (run / "pretrained.pt").exists() and not list(run.rglob("*.tmp"))
    _resume_in_process(run)  # space again: the resume writes the export the full disk refused
    _assert_same_export(reference / "pretrained.pt", run / "pretrained.pt")


def _interrupt_after_step_1(run: Path, tmp: Path, sig: int, extra: list[str] = ()) -> tuple[int, str]:
    marker, go = tmp / f"at_step_{sig}", tmp / f"go_{sig}"
    proc = _train_cli([*extra, f"+callbacks.wait._target_={__name__}.WaitAfterStep", "+callbacks.wait.step=1",
                       f"+callbacks.wait.marker={marker}", f"+callbacks.wait.go={go}"], run)
    deadline = time.time() + 240
    while not marker.exists():
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.time() < deadline, "the run never reached step 1"
        time.sleep(0.1)
    proc.send_signal(sig)
    time.sleep(0.3)  # the handler runs in the main thread, between two sleeps of the waiting callback
    go.write_text("")
    return _finish(proc)


def test_sigterm_keeps_last_ckpt_exits_143_skips_the_next_stage_and_resumes_exactly(reference, tmp_path):
    run = tmp_path / "run"
    two_stage = ["finetune=['task=segmentation']"]
    code, err = _interrupt_after_step_1(run, tmp_path, signal.SIGTERM, two_stage)
    assert code == 143, err[-3000:]
    assert err.strip().splitlines()[-1] == "interrupted by SIGTERM at step 1; resume with resume=auto"
    assert [ln for ln in err.splitlines() if ln.startswith("interrupted")] == [err.strip().splitlines()[-1]]
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)["global_step"] == 1
    assert not (run / "pretrained.pt").exists()
    assert not (run / "finetune").exists()  # the fine-tune stage never started
    assert not list(run.rglob("*.tmp"))

    _resume_in_process(run)  # the pre-training alone (its second stage would cost ~10 s)
    _assert_same_weights(reference / "checkpoints" / "last.ckpt", run / "checkpoints" / "last.ckpt")
    _assert_same_export(reference / "pretrained.pt", run / "pretrained.pt")


def test_sigint_keeps_last_ckpt_and_exits_130(tmp_path, capsys):
    """Ctrl-C (in this process: the same guarded_train as train.py; the handlers are given back afterwards)."""
    from tests.conftest import compose_config
    from unipad.app.run import guarded_train

    run = tmp_path / "run"
    before = signal.getsignal(signal.SIGINT)
    over = [f"+callbacks.sig._target_={__name__}.SignalAfterStep", "+callbacks.sig.step=1",
            f"+callbacks.sig.signum={int(signal.SIGINT)}"]
    with pytest.raises(SystemExit) as e:
        guarded_train(compose_config([*COMMON, *over], run_dir=run))
    assert e.value.code == 130
    assert capsys.readouterr().err.strip().splitlines() == ["interrupted by SIGINT at step 1; resume with resume=auto"]
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)["global_step"] == 1
    assert not (run / "pretrained.pt").exists()
    assert signal.getsignal(signal.SIGINT) is before


def test_eval_refuses_a_non_finite_export(reference, tmp_path):
    payload = torch.load(reference / "pretrained.pt", weights_only=False)
    sd = payload["parts"]["lidar_encoder"]
    first = min(k for k, v in sd.items() if v.is_floating_point())
    sd[first] = sd[first].clone().fill_(float("nan"))
    bad = tmp_path / "pretrained.pt"
    torch.save(payload, bad)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "eval.py", f"ckpt={bad}", f"out={tmp_path / 'eval'}"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=240, check=False)
    assert out.returncode == 2, out.stderr[-3000:]
    lines = out.stderr.strip().splitlines()
    assert lines == [(f"error: ckpt={bad}: part 'lidar_encoder': non-finite weights (NaN/Inf) in ['{first}']; "
                      "refusing to load them")], lines
    assert not (tmp_path / "eval" / "metrics.json").exists()


def test_a_run_folder_in_use_is_refused_and_free_again_after(tmp_path):
    """Two runs (or resumes) of one folder: the second is refused in one line naming the PID, before it touches
    anything; a lock left by a process that is gone never blocks (the kernel drops it)."""
    from unipad.artifacts.run_folder import LOCK_NAME, lock_run_dir

    run = tmp_path / "run"
    run.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; sys.path.insert(0, sys.argv[1]); "
                               "from pathlib import Path; from unipad.artifacts.run_folder import lock_run_dir; "
                               "f = lock_run_dir(Path(sys.argv[2])); print('locked', flush=True); time.sleep(60)",
                               str(ROOT), str(run)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        (run / ".keep.pt.123.abc.tmp").write_bytes(b"")  # a stale-looking temp file the refused run must not touch
        out = subprocess.run([sys.executable, "train.py", *COMMON, f"hydra.run.dir={run}", f"paths.run_dir={run}"],
                             cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
        assert out.returncode == 2, out.stderr[-2000:]
        assert out.stderr.strip().splitlines() == [
            f"error: paths.run_dir={run} is in use by PID {holder.pid} (another run or resume of this folder); "
            "wait for it to end or give another paths.run_dir"]
        assert (run / ".keep.pt.123.abc.tmp").exists() and not (run / "config.yaml").exists()
    finally:
        holder.kill()
        holder.wait()
    lock = lock_run_dir(run)  # the holder is gone: free again, and this process's PID is recorded
    assert (run / LOCK_NAME).read_text() == str(os.getpid())
    lock.close()
