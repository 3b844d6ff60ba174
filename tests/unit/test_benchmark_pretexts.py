"""benchmarks/pretexts.py without training: its arms cover the pretext group and compose to the objective's run
(same data and step budget per modality), and a finished run folder gives the entry (start / end, beats start)."""
import json
from pathlib import Path

import pytest
import yaml
from hydra.utils import instantiate

from benchmarks import pretexts, step
from tests.conftest import compose_config

ROOT = Path(__file__).resolve().parents[2]


def test_the_arms_cover_every_pretext_option_and_every_objective_has_a_metric():
    options = {p.stem for p in (ROOT / "conf" / "pretext").glob("*.yaml")}
    assert {pretext for _, pretext in pretexts.ARMS.values()} == options
    assert set(pretexts.METRIC) == options
    assert {modality for modality, _ in pretexts.ARMS.values()} == set(pretexts.MODALITY)


@pytest.mark.parametrize("arm", ["lidar/mae", "lidar/contrast", "camera/depth"])
def test_an_arm_composes_to_its_objective_with_the_step_budget(arm, tmp_path):
    cfg = compose_config(pretexts.arm_overrides(arm, 7, tmp_path), run_dir=tmp_path)
    modality, pretext = pretexts.ARMS[arm]
    assert cfg.trainer.max_steps == 7 and cfg.validate_before_fit
    assert cfg.optimized_metric == yaml.safe_load((ROOT / "conf/pretext" / f"{pretext}.yaml").read_text())[
        "optimized_metric"]
    assert cfg.recipe.name == f"pretrain_{modality}"
    if pretext == "contrast":  # the frozen 2D network: the stage2d job's export in the same work dir
        assert cfg.task.pretext.image_net.weights == str(tmp_path / "stage2d" / "pretrained.pt")
    with pytest.raises(ValueError, match="arm 'lidar/nope': expected one of lidar/render"):
        pretexts.arm_overrides("lidar/nope", 7, tmp_path)


def _run_folder(folder: Path, start: dict, end: dict, metric: str) -> None:
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text(json.dumps({"start": start, "end": end}))
    rows = [{"step": 16, **start}, {"step": 32, **end}]
    (folder / "metrics.json").write_text(json.dumps({"history": rows, "first": rows[0], "last": rows[-1]}))
    (folder / "config.yaml").write_text(yaml.safe_dump({"optimized_metric": metric}))


def test_the_entry_reads_start_and_end_and_says_whether_each_beats_its_start(tmp_path, capsys):
    folder = tmp_path / "lidar_occupancy"
    # the loss falls, the accuracy (higher is better) falls too: improved, metric not improved
    _run_folder(folder, {"val/loss_occupancy": 0.7, "val/occupancy_acc": 0.6},
                {"val/loss_occupancy": 0.5, "val/occupancy_acc": 0.55}, "val/loss_occupancy")
    e = pretexts.entry("lidar/occupancy", folder, 12.5, ["train.py", "pretext=occupancy", f"paths.run_dir={folder}"])
    assert (e["start"], e["end"], e["improved"]) == (0.7, 0.5, True)
    assert (e["metric_start"], e["metric_end"], e["metric_improved"]) == (0.6, 0.55, False)
    assert e["steps"] == 32 and [c["step"] for c in e["curve"]] == [16, 32]
    out = tmp_path / "pretexts.json"
    pretexts.write(out, {"lidar/occupancy": e}, {"preset": "cpu"})
    assert pretexts.main(["--report-only", "--out", str(out)]) == 0
    assert "| lidar/occupancy | `val/loss_occupancy` | 0.7 | 0.5 | yes | `val/occupancy_acc` | 0.6 | 0.55 | 32 | 12 |" \
        in capsys.readouterr().out
    _run_folder(tmp_path / "lidar_mae", {"val/loss_chamfer": 1.0, "val/chamfer_m": 0.2}, {}, "val/loss_chamfer")
    with pytest.raises(SystemExit, match="summary.json: expected 'start' and 'end' metrics"):
        pretexts.entry("lidar/mae", tmp_path / "lidar_mae", None, ["train.py"])


def test_a_finished_run_folder_is_reused_without_training(tmp_path):
    folder = tmp_path / "lidar_render"
    folder.mkdir()
    (folder / "pretrained.pt").write_bytes(b"")
    wall, cmd = pretexts.train("lidar/render", ["pretext=render"], folder, ["threads=1"])
    assert wall is None and cmd[:3] == ["train.py", "pretext=render", "threads=1"] and "resume=auto" in cmd


def test_step_benchmark_has_a_case_per_competing_objective_and_a_loadable_timing_2d_stage():
    options = {p.stem for p in (ROOT / "conf" / "pretext").glob("*.yaml")} - {"render"}
    cased = {o.partition("=")[2] for over in step.PRETEXT_CASES.values() for o in over if o.startswith("pretext=")}
    assert cased == options and not set(step.PRETEXT_CASES) & (set(step.CASES) | set(step.FINETUNE_CASES))
    over = step.resolve(step.PRETEXT_CASES["pretext: lidar contrast"], "test")
    assert step.STAGE_2D not in " ".join(over) and Path(over[-1].partition("=")[2]).is_file()
    assert step.resolve(step.PRETEXT_CASES["pretext: lidar contrast"], "test") == over  # exported once
    assert step.resolve(step.PRETEXT_CASES["pretext: lidar mae"], "test") == step.PRETEXT_CASES["pretext: lidar mae"]
    contrast = instantiate(step._compose(["preset=test", *over]).task.pretext)  # init=stage loads it (random: refused)
    assert contrast.image_net.init == "stage" and not contrast.image_net.training
