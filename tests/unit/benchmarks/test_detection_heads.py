"""benchmarks/detection_heads.py: a real case runs in its own process and reports its numbers.

One head (the paper's UVTR head): the measuring code is the same for both, and each head's training is tested in
tests/integration/test_detection.py; a second case would add ~10 s of process start-up to the suite."""
import sys

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import detection_heads

pytestmark = pytest.mark.slow


def test_a_case_reports_step_head_time_and_memory():
    head = "uvtr"
    assert head in detection_heads.HEADS
    row = detection_heads.run_case("lidar", head, "test", repeats=1, threads=1)
    assert f"head={head}" in row["overrides"] and "preset=test" in row["overrides"]
    assert 0 < row["head_s"] < row["step_s"] and row["peak_rss_gib"] > 0 and row["step_growth_gib"] >= 0
    assert row["head_params_m"] > 0 and row["batch_size"] >= 1
