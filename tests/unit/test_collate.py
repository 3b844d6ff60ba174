"""Sweeps that survive a failing job: a job's outcome file (unipad/sweeps/sweep_job.py), its collation with failed jobs
(sweeps/collate.py) and the multirun-end summary (unipad.sweeps.multirun_summary), on hand-made sweep folders."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from unipad.sweeps import collate
from unipad.sweeps.multirun_summary import MultirunSummary
from unipad.sweeps.sweep_job import read_job_status, run_sweep_job


def _job(sweep: Path, num: int, ratio: str, status: dict | None, value: float | None = None) -> Path:
    """A job folder as Hydra + train.py leave it: overrides, job_status.json, metrics.json when it validated."""
    job = sweep / str(num)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(f"- preset=test\n- mask.ratio={ratio}\n")
    if status is not None:
        (job / "job_status.json").write_text(json.dumps(status))
    if value is not None:
        row = {"epoch": 0, "step": 2, "val/loss_depth": value, "val/depth_l1": 2 * value}
        (job / "metrics.json").write_text(json.dumps({"history": [row], "first": row, "last": row}))
    return job


def _sweep(tmp_path: Path) -> Path:
    sweep = tmp_path / "sweep"
    ok = {"status": "ok", "stage": "pretrain", "metric": "val/loss_depth"}
    _job(sweep, 0, "1.5", {"status": "failed", "error": "error: mask.ratio=1.5: expected a value in (0, 1)"})
    _job(sweep, 1, "0.5", {**ok, "value": 0.25}, 0.25)
    _job(sweep, 2, "0.8", {**ok, "value": 0.5}, 0.5)
    return sweep


def _raise(exc: BaseException):
    def run():
        raise exc
    return run


def test_run_sweep_job_turns_each_failure_into_a_result(tmp_path, capsys):
    assert run_sweep_job(tmp_path, lambda: ("finetune", "val/NDS", 0.125)) == 0.125
    assert read_job_status(tmp_path) == {"status": "ok", "stage": "finetune", "metric": "val/NDS", "value": 0.125}

    assert run_sweep_job(tmp_path, _raise(ValueError("finetune=3: expected a list"))) is None  # train.py's own check
    assert read_job_status(tmp_path) == {"status": "failed", "error": "error: finetune=3: expected a list",
                                         "exit_code": 2}

    def bad_input():  # unipad.app.run.guarded_train: its one line on stderr, then SystemExit(2)
        print("warming up", file=sys.stderr)
        print("error: data.root=/x: not a folder", file=sys.stderr)
        raise SystemExit(2)

    assert run_sweep_job(tmp_path, bad_input) is None
    assert read_job_status(tmp_path) == {"status": "failed", "error": "error: data.root=/x: not a folder",
                                         "exit_code": 2}
    assert run_sweep_job(tmp_path, _raise(KeyError("seed"))) is None  # a bug: traceback, then the line
    assert read_job_status(tmp_path) == {"status": "failed", "error": "error: KeyError: 'seed'", "exit_code": 1}
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and err.endswith("error: KeyError: 'seed'\n")
    assert err.count("error: data.root=/x: not a folder") == 1  # passed through once, not repeated

    def sigterm():
        print("interrupted by SIGTERM at step 4; resume with resume=auto", file=sys.stderr)
        raise SystemExit(143)

    with pytest.raises(SystemExit) as stop:  # a signal stops the whole sweep
        run_sweep_job(tmp_path, sigterm)
    assert stop.value.code == 143
    assert read_job_status(tmp_path)["status"] == "interrupted"
    (tmp_path / "job_status.json").write_text("{")
    assert read_job_status(tmp_path)["status"] == "failed"  # a garbled file is not a success


def test_collate_lists_failed_jobs_with_their_error_line(tmp_path, capsys):
    sweep = _sweep(tmp_path)
    _job(sweep, 3, "0.9", None)  # no status, no metrics: still running (or from an older version)
    jobs = collate.read_jobs(sweep, "val/loss_depth")
    assert [j["dir"].name for j in collate.failed_jobs(jobs)] == ["0"]
    text, rows = collate.report(jobs, "val/loss_depth")
    assert text == (
        "| mask.ratio | val/loss_depth | seeds | failed |\n|---|---|---|---|\n"
        "| 1.5 | n/a | 0 | 0 |\n| 0.5 | 0.2500 | 1 | - |\n| 0.8 | 0.5000 | 1 | - |\n| 0.9 | n/a | 0 | 3 |\n"
        "\n1 of 4 jobs failed:\n- job 0 (mask.ratio=1.5): error: mask.ratio=1.5: expected a value in (0, 1)\n")
    assert rows == [("0.5", 0.25, 0.0, 1), ("0.8", 0.5, 0.0, 1)]
    assert collate.main([str(sweep), "--metric", "val/loss_depth"]) == 1  # by hand: the same listing, exit 1
    out = capsys.readouterr()
    assert out.out == text and out.err == "error: 1 of 4 jobs failed: 0\n"


def test_plot_labels_both_axes(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    labels = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, path, **kw: labels.append(
        (fig.axes[0].get_xlabel(), fig.axes[0].get_ylabel(), [t.get_text() for t in fig.axes[0].get_xticklabels()])))
    collate.plot([("0.5", 0.25, 0.0, 1), ("0.8", 0.5, 0.1, 2)], "val/NDS", tmp_path / "p.png", xlabel="mask.ratio")
    assert labels == [("mask.ratio", "val/NDS", ["0.5", "0.8"])]


def test_multirun_summary_writes_table_and_plot_and_exits_1_when_a_job_failed(tmp_path, capsys):
    sweep = _sweep(tmp_path)
    config = OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep)}}, "optimized_metric": "val/other"})
    with pytest.raises(SystemExit) as stop:
        MultirunSummary().on_multirun_end(config=config)
    assert stop.value.code == 1
    out = capsys.readouterr()
    table = (sweep / "summary.md").read_text()  # the metric the jobs report, not the sweep config's
    assert table.startswith("| mask.ratio | val/loss_depth |") and "| 0.8 | 0.5000 | 1 | - |" in table
    assert "- job 0 (mask.ratio=1.5): error: mask.ratio=1.5: expected a value in (0, 1)" in table
    assert table in out.out and (sweep / "summary.png").stat().st_size > 0
    assert out.err == f"error: 1 of 3 jobs failed: 0 (their error lines: {sweep / 'summary.md'})\n"

    (sweep / "0" / "job_status.json").unlink()  # that job re-run and still running: no failure, exit 0
    MultirunSummary(metric="val/depth_l1").on_multirun_end(config=config)
    assert "| 0.8 | 1.0000 | 1 | - |" in (sweep / "summary.md").read_text()
    with pytest.raises(ValueError, match="multirun_summary.stage='tune'"):
        MultirunSummary(stage="tune")


def test_the_collator_starts_without_torch():
    """``sweeps/collate.py`` reads JSON and YAML: importing it must not import torch (about 5 s of start-up per run;
    unipad.artifacts.checkpoint imports torch inside the functions that use it)."""
    import subprocess

    code = "import sys, unipad.sweeps.collate; print(sorted(m for m in ('torch', 'lightning') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout
