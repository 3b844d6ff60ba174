"""benchmarks/step_ab.py: a case measured in-process on this tree's code, and bad arguments refused in one line."""
import sys

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import step_ab

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize("overrides", [["modality=lidar"], ["task=segmentation"]])
def test_a_case_times_steps_of_this_trees_code(overrides):
    row = step_ab.measure(ROOT, overrides, "test", repeats=2)
    assert 0 < row["best_s"] <= row["median_s"] and row["peak_rss_gib"] > 0 and row["threads"] == 1
    assert row["unipad"] == str((ROOT / "unipad").resolve())


def test_bad_arguments_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        step_ab.main(["--old", str(tmp_path)])
    assert stop.value.code == 2 and "expected a checkout of this project" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        step_ab.main(["--old", str(ROOT), "--only", "nope"])
    assert stop.value.code == 2 and "unknown case" in capsys.readouterr().err
