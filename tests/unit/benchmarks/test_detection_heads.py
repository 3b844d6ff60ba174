"""benchmarks/detection_heads.py: one real case of each head runs in its own process and reports its numbers."""
import sys

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import detection_heads

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("head", detection_heads.HEADS)
def test_a_case_reports_step_head_time_and_memory(head):
    row = detection_heads.run_case("lidar", head, "test", repeats=1, threads=1)
    assert f"head={head}" in row["overrides"] and "preset=test" in row["overrides"]
    assert 0 < row["head_s"] < row["step_s"] and row["peak_rss_gib"] > 0 and row["step_growth_gib"] >= 0
    assert row["head_params_m"] > 0 and row["batch_size"] >= 1
