"""Smoke test of the pre-training-gain benchmark: the --quick preset runs end to end with real jobs."""
import json
import subprocess
import sys

from tests.conftest import ROOT


def test_quick_pretrain_gain_runs_and_reports_devkit_metrics(tmp_path):
    out = subprocess.run([sys.executable, "benchmarks/pretrain_gain.py", "--preset", "quick", "--only", "lidar_det",
                          "--work-dir", str(tmp_path / "jobs"), "--out", str(tmp_path / "res")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads((tmp_path / "res" / "results.json").read_text())
    assert res["overrides"]["lidar_det"] == ["experiment=gain/quick/lidar_det"]  # each job kind is an experiment file
    row = res["rows"][0]  # the study's score first, then mAP and the validation loss
    assert [r["metric"] for r in res["rows"]] == ["val/NDS", "val/mAP", "val/loss"]
    assert len(row["scratch"]) == len(row["pretrained"]) == 1 and row["pretrained_better_seeds"] in (0, 1)
    assert 0.0 <= row["scratch_mean"] <= 1.0 and 0.0 <= row["pretrained_mean"] <= 1.0
    assert (tmp_path / "res" / "pretrain_gain.png").stat().st_size > 0
    assert "| LiDAR detection | experiment's | NDS (DetectionEval) |" in out.stdout
    # the pre-trained arm really loaded the export
    log = (tmp_path / "jobs" / "lidar_det_pretrained_s0.log").read_text()
    assert "loaded parts: lidar_encoder" in log
