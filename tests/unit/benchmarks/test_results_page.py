"""docs/results.md is generated from the committed result JSON: it must match what the files give."""
import json

from benchmarks import results_page as R


def test_results_page_is_up_to_date():
    assert R.main(["--check"]) == 0, "run: python benchmarks/results_page.py"


def test_every_camera_number_on_the_page_comes_from_the_json(tmp_path, monkeypatch):
    cam = {"pretrain": {"abs_rel": 0.1234, "abs_rel_masked": 0.2345, "psnr": 19.87, "n_seeds": 3},
           "scratch_100": {"nds": 0.311, "map": 0.122, "car_ap": 0.333, "n_seeds": 2},
           "gain_5": {"mean_nds_diff": 0.0456, "nds_diffs": [0.04, 0.05, 0.0468]}}
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    monkeypatch.setitem(R.SOURCES, "camera", tmp_path / "camera.json")
    monkeypatch.setitem(R.SOURCES, "coverage", tmp_path / "none.json")
    page = R.render_page()
    for text in ("0.123 / 0.234", "19.9 dB", "0.311 / 0.122 / 0.333", "at 5 % labels", "mean 0.046 (0.040, 0.050, 0.047)"):
        assert text in page, text
    # the paper's +31 % is a full-label gain: a 5 % row is not set beside it as if it were that fraction's
    row = next(line for line in page.splitlines() if "NDS at 5 % labels (per pre-training seed)" in line)
    assert "the paper: none at this fraction" in row


def test_each_gain_study_config_that_has_reported_gets_its_rows(tmp_path, monkeypatch):
    sealed = {"seg": {"primary": {"endpoint": "miou at 5 % labels", "mean_diff": None, "ci95": None, "n_replicates": 0,
                                  "status": "test scenes sealed until the study is finished (4 of 18 fine-tunes)"}}}
    scored = {"lidar_det_uvtr": {"primary": {"endpoint": "NDS at 20 % labels", "mean_diff": 0.0512,
                                             "ci95": [0.0101, 0.0934], "n_replicates": 3, "status": "scored"}}}
    (tmp_path / "lidar.json").write_text(json.dumps(sealed))
    (tmp_path / "t34.json").write_text(json.dumps(scored))
    monkeypatch.setitem(R.SOURCES, "gain_v2", tmp_path / "none.json")
    monkeypatch.setitem(R.SOURCES, "gain_v2_lidar", tmp_path / "lidar.json")
    monkeypatch.setitem(R.SOURCES, "gain_v2_tables_3_4", tmp_path / "t34.json")
    page = R.render_page()
    assert "*Not run yet*" not in page.split("## Pre-training gain")[1].split("## ")[0]
    assert ("| lidar | seg | miou at 5 % labels | – | [–, –] | 0 | test scenes sealed until the study is finished "
            "(4 of 18 fine-tunes) |") in page
    assert "| tables_3_4 | lidar_det_uvtr | NDS at 20 % labels | 0.051 | [0.010, 0.093] | 3 | scored |" in page
