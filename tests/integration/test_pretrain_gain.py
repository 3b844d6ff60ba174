"""Smoke test of the pre-training-gain benchmark: the quick preset runs end to end with real jobs."""
import json
import subprocess
import sys

from tests.conftest import ROOT


def test_quick_pretrain_gain_runs_and_reports_devkit_metrics(tmp_path):
    out = subprocess.run([sys.executable, "benchmarks/pretrain_gain.py", "--preset", "quick", "--only", "lidar_det",
                          "--fractions", "0.5", "--work-dir", str(tmp_path / "jobs"),
                          "--out", str(tmp_path / "res")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads((tmp_path / "res" / "results.json").read_text())
    assert res["overrides"]["lidar_det"] == ["experiment=gain/quick/lidar_det"]  # each job kind is an experiment file
    # one label fraction (the plan of several, one pre-training serving all: tests/unit/benchmarks/
    # test_pretrain_gain_plan.py): the study's score first, then mAP and the validation loss
    assert [(r["fraction"], r["metric"]) for r in res["rows"]] == [(0.5, m) for m in ("val/NDS", "val/mAP", "val/loss")]
    row = res["rows"][0]
    assert len(row["scratch"]) == len(row["pretrained"]) == 1 and row["pretrained_better_seeds"] in (0, 1)
    assert 0.0 <= row["scratch_mean"] <= 1.0 and 0.0 <= row["pretrained_mean"] <= 1.0
    assert (tmp_path / "res" / "pretrain_gain.png").stat().st_size > 0
    assert "| LiDAR detection | 50 % | NDS (DetectionEval) |" in out.stdout
    jobs = tmp_path / "jobs"
    assert sorted(p.name for p in jobs.iterdir() if p.is_dir()) == [
        "lidar_det_pretrained_f50_s0", "lidar_det_scratch_f50_s0", "pretrain_lidar_s0"]
    # the pre-trained arm really loaded the export; scored on the held-out split
    log = (jobs / "lidar_det_pretrained_f50_s0.log").read_text()
    assert "loaded parts: lidar_encoder" in log and "devkit synthetic_val: NDS" in log
    # the label subset: 2 of the 4 training frames (2 scenes x 2) at 50 %
    assert "label_fraction=0.5 keeps 2 keyframes" in (jobs / "lidar_det_scratch_f50_s0.log").read_text()
