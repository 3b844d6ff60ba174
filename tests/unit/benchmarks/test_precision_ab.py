"""benchmarks/precision_ab.py: both precisions step the same task, interleaved, and the ratio is of their bests."""
import json
import sys

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import precision_ab


def test_precision_ab_times_both_precisions(tmp_path):
    out = tmp_path / "p.json"
    assert precision_ab.main(["--preset", "test", "--rounds", "1", "--only", "LiDAR pre-training", "--out", str(out)]) == 0
    row = json.loads(out.read_text())["rows"]["LiDAR pre-training"]
    assert len(row["times"]["fp32"]) == len(row["times"]["bf16"]) == 1
    assert row["fp32_over_bf16"] == row["fp32_best_s"] / row["bf16_best_s"] and row["bf16_best_s"] > 0
