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
