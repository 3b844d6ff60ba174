"""benchmarks/pretrain_gain.py scheduling: every pre-trained arm waits for its own seed's pre-training."""
import sys
import threading
import time

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import pretrain_gain  # noqa: E402


def test_plan_lists_every_arm_and_its_dependency(tmp_path):
    jobs = pretrain_gain.plan(pretrain_gain.PRESETS["default"], [0, 1], list(pretrain_gain.STUDIES), tmp_path, ["threads=1"])
    names = [j.name for j in jobs]
    assert len(names) == len(set(names)) == 2 * (2 + 3 * 2)
    by_name = {j.name: j for j in jobs}
    for j in jobs:
        assert "threads=1" in j.overrides and f"seed={j.name[-1]}" in j.overrides
        if "_pretrained_" in j.name:
            pre = "pretrain_camera" if j.name.startswith("cam_det") else "pretrain_lidar"
            assert j.after == f"{pre}_s{j.name[-1]}"
            assert f"pretrained={tmp_path / j.after / 'pretrained.pt'}" in j.overrides
        else:
            assert j.after is None
        assert j.name in by_name and j.run_dir == tmp_path / j.name


def test_run_all_respects_dependencies_and_parallelism(tmp_path, monkeypatch):
    jobs = pretrain_gain.plan(pretrain_gain.PRESETS["quick"], [0, 1], ["seg", "cam_det"], tmp_path, [])
    lock, running, peak, finished, started = threading.Lock(), [0], [0], set(), {}

    def fake_run_job(name, overrides, run_dir, log):
        with lock:
            started[name] = set(finished)
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.02)
        with lock:
            running[0] -= 1
            finished.add(run_dir.name)
        return {"val/x": 1.0}, 0.02

    monkeypatch.setattr(pretrain_gain, "run_job", fake_run_job)
    done = pretrain_gain.run_all(jobs, 2, lambda msg: None)
    assert set(done) == {j.name for j in jobs}
    assert peak[0] == 2
    for j in jobs:
        if j.after is not None:
            assert j.after in started[j.name], f"{j.name} started before {j.after} finished"
