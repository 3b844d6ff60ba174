"""benchmarks/gt_paste.py: both arms compose with the same data and schedule, differ only by GT-paste + CBGS, and
the report pairs them per seed."""
import sys

import pytest

from tests.conftest import ROOT, compose_with_init
from unipad.app.config_checks import check_config

sys.path.insert(0, str(ROOT / "benchmarks"))
import gt_paste


def test_arms_differ_only_by_paste_and_cbgs(tmp_path):
    plain, paste = (compose_with_init(gt_paste.job_overrides(f"{a}_s1", 50), run_dir=tmp_path) for a in ("plain", "paste"))
    for cfg in (plain, paste):
        check_config(cfg)
        assert cfg.seed == 1 and cfg.trainer.max_steps == 50 and cfg.data.train_scenes == 40
        assert cfg.augment.lidar.rot_range == pytest.approx([-0.785, 0.785], abs=1e-3)
    assert plain.augment.get("object_paste") is None and not plain.data.cbgs
    assert paste.augment.object_paste.min_points == 5 and paste.data.cbgs


def test_bad_job_name_is_one_line():
    with pytest.raises(ValueError, match="expected <arm>_s<seed>"):
        gt_paste.job_overrides("pasted_s0", 10)


def test_report_pairs_arms_per_seed(tmp_path):
    def res(nds, car):
        return {"test": {"val/NDS": nds, "val/AP_car": car}}

    results = {"plain_s0": res(0.2, 0.1), "paste_s0": res(0.3, 0.1), "plain_s1": res(0.4, 0.3), "paste_s1": res(0.3, 0.5),
               "plain_s2": res(0.1, 0.1)}  # seed 2 has no pair yet: left out
    out = gt_paste.report(results, tmp_path / "gt_paste.json")
    assert out["seeds"] == [0, 1]
    assert out["metrics"]["val/NDS"]["diffs"] == pytest.approx([0.1, -0.1])
    assert out["metrics"]["val/AP_car"]["mean_diff"] == pytest.approx(0.1)
    assert out["metrics"]["val/AP_car"]["seeds_paste_better"] == 1
    assert "| NDS | 0.300 | 0.300 |" in gt_paste.table(out)
