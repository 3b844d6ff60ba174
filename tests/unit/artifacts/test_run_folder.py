"""The run folder's config.yaml, summary.json and lock: written, read back, bad files named."""
import pytest
from omegaconf import OmegaConf

from unipad.artifacts.run_folder import read_summary, stored_command_line, write_run_config, write_summary


def test_run_config_and_summary_round_trip(tmp_path):
    cfg = OmegaConf.create({"lr": 2e-4, "scaled": "${lr}", "command_line": ["task=segmentation", "+x=1"]})
    path = write_run_config(tmp_path, cfg)
    assert path == tmp_path / "config.yaml" and "scaled: 0.0002" in path.read_text()  # resolved
    assert stored_command_line(tmp_path) == ["task=segmentation", "+x=1"]
    assert stored_command_line(tmp_path / "absent") is None
    path.write_text("command_line: task=x\n")
    with pytest.raises(ValueError, match=r"config\.yaml: command_line='task=x': expected a list of override strings"):
        stored_command_line(tmp_path)
    assert read_summary(tmp_path) == {}
    write_summary(tmp_path, {"val/loss": 2.0}, {"val/loss": 1.0})
    assert read_summary(tmp_path) == {"start": {"val/loss": 2.0}, "end": {"val/loss": 1.0}}
    (tmp_path / "summary.json").write_text("{trunc")
    assert read_summary(tmp_path) == {}


def test_metrics_file_round_trip_and_bad_files(tmp_path):
    from unipad.artifacts.run_folder import read_metrics, write_metrics

    path = tmp_path / "metrics.json"
    assert read_metrics(path) is None
    rows = [{"epoch": 0, "step": 2, "val/loss": 3.0}, {"epoch": 1, "step": 4, "val/loss": 2.5}]
    write_metrics(path, rows)
    assert read_metrics(path) == {"history": rows, "first": rows[0], "last": rows[1]}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]  # no temp file left
    path.write_text('{"history": [')
    with pytest.raises(ValueError, match=r"metrics\.json: unreadable metrics file \(JSONDecodeError\)"):
        read_metrics(path)
    with pytest.raises(ValueError, match="no validation row"):
        write_metrics(path, [])


def test_remove_stub_removes_only_a_folder_that_holds_what_a_start_writes(tmp_path):
    from unipad.artifacts.run_folder import remove_stub

    stub = tmp_path / "stub"
    (stub / ".hydra").mkdir(parents=True)
    (stub / ".hydra" / "config.yaml").write_text("a: 1\n")
    (stub / "train.log").write_text("")
    assert remove_stub(stub) and not stub.exists()
    kept = tmp_path / "kept"
    (kept / ".hydra").mkdir(parents=True)
    (kept / "notes.txt").write_text("mine")
    assert not remove_stub(kept) and (kept / "notes.txt").is_file()
    assert not remove_stub(tmp_path / "absent")
