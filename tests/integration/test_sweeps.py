"""A real multirun through train.py in which one job has a bad value: the other job still runs, the multirun-end
summary lists both (the failed one with its error line) and the multirun exits non-zero."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow
BAD = "error: mask.ratio=1.5: expected a value in (0, 1)"


def test_multirun_survives_a_failing_job_and_prints_the_comparison(tmp_path):
    sweep = tmp_path / "sweep"
    # the bad job first (its SystemExit(2) used to end the sweep there); the callback named, not left to the default
    out = subprocess.run(
        [sys.executable, "train.py", "-m", "hydra/callbacks=multirun_summary", "preset=test", "threads=1",
         "mask.ratio=1.5,0.5", "logger=none", "callbacks.render_maps=null", "validate_before_fit=false",
         "trainer.enable_progress_bar=false", f"hydra.sweep.dir={sweep}"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )
    assert out.returncode == 1, out.stderr[-3000:]
    assert out.stderr.splitlines() == [BAD, f"error: 1 of 2 jobs failed: 0 (their error lines: {sweep / 'summary.md'})"]
    assert json.loads((sweep / "0" / "job_status.json").read_text()) == {"status": "failed", "error": BAD,
                                                                          "exit_code": 2}
    good = json.loads((sweep / "1" / "job_status.json").read_text())
    assert good["status"] == "ok" and good["metric"] == "val/loss_depth" and good["value"] > 0
    assert (sweep / "1" / "pretrained.pt").is_file()
    table = (sweep / "summary.md").read_text()
    assert table.splitlines()[:4] == ["| mask.ratio | val/loss_depth | seeds | failed |", "|---|---|---|---|",
                                      "| 1.5 | n/a | 0 | 0 |", f"| 0.5 | {good['value']:.4f} | 1 | - |"]
    assert f"- job 0 (mask.ratio=1.5): {BAD}" in table and table in out.stdout  # printed as written
    assert (sweep / "summary.png").stat().st_size > 0
