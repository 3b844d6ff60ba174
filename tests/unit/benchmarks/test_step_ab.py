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


def test_new_precision_bf16_runs_the_loss_under_bf16_autocast(monkeypatch):
    import step
    import torch

    seen, real = [], step.step_loss

    def recording(task, batch, i):
        seen.append((torch.is_autocast_enabled("cpu"), torch.get_autocast_dtype("cpu")))
        return real(task, batch, i)

    monkeypatch.setattr(step, "step_loss", recording)
    row = step_ab.measure(ROOT, ["task=segmentation"], "test", repeats=1, bf16=True)
    assert row["bf16"] is True and seen == [(True, torch.bfloat16)] * 2
    seen.clear()
    assert step_ab.measure(ROOT, ["task=segmentation"], "test", repeats=1)["bf16"] is False
    assert [on for on, _ in seen] == [False, False]
