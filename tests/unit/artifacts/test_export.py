"""The export file: written atomically without NaN/Inf, read back with one-line errors."""
import pytest
import torch
from torch import nn

from unipad.artifacts.export import export_pretrained, read_pretrained
from unipad.artifacts.handoff import load_pretrained


def test_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_pretrained(tmp_path / "nope.pt", {})
    bad = tmp_path / "trunc.pt"
    export_pretrained(bad, {"a": nn.Linear(2, 2)}, None)
    bad.write_bytes(bad.read_bytes()[:50])
    with pytest.raises(ValueError, match="trunc.pt: truncated or corrupt file of"):
        read_pretrained(bad)
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(ValueError, match="not a unipad export"):
        read_pretrained(other)
    with pytest.raises(ValueError, match="has no part 'camera_encoder'"):
        load_pretrained(_good(tmp_path), {"camera_encoder": nn.Linear(2, 2)})


def _good(tmp_path):
    return export_pretrained(tmp_path / "good.pt", {"lidar_encoder": nn.Linear(2, 2)}, None)


def test_non_finite_weights_never_exported(tmp_path):
    net = nn.Linear(2, 2)
    with torch.no_grad():
        net.weight[0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        export_pretrained(tmp_path / "p.pt", {"lidar_encoder": net}, None)
    assert not (tmp_path / "p.pt").exists()


def test_write_export_keeps_the_format_and_its_provenance_and_exported_step_reads_the_step(tmp_path):
    from unipad.artifacts.export import FORMAT_VERSION, exported_step, write_export

    w = torch.arange(4.0, requires_grad=True)
    path = write_export(tmp_path / "e.pt", {"fpn": {"w": w}}, {"task": {}}, {"global_step": 12},
                        converted_from={"file": "x.pth"})
    payload = torch.load(path, weights_only=False)
    assert list(payload) == ["format_version", "unipad_version", "parts", "config", "metrics", "converted_from"]
    assert payload["format_version"] == FORMAT_VERSION and payload["converted_from"] == {"file": "x.pth"}
    assert torch.equal(payload["parts"]["fpn"]["w"], w.detach()) and not payload["parts"]["fpn"]["w"].requires_grad
    assert read_pretrained(path)["metrics"] == {"global_step": 12}
    assert exported_step(path) == 12
    assert exported_step(tmp_path / "none.pt") is None
    (tmp_path / "bad.pt").write_bytes(path.read_bytes()[:30])
    assert exported_step(tmp_path / "bad.pt") is None
    with pytest.raises(ValueError, match=r"^x: part 'fpn' has non-finite weights in \['w'\]; refusing to write$"):
        write_export(tmp_path / "n.pt", {"fpn": {"w": torch.tensor([float("inf")])}}, None, where="x")
    assert not (tmp_path / "n.pt").exists()


def _old_form(task: dict, moved: dict) -> dict:
    """The task node as a unipad before task.evaluator / pictures / unet stored it."""
    nodes = {node for node, _, _ in moved.values()}
    old = {k: v for k, v in task.items() if k not in nodes}
    for key, (node, sub, inner) in moved.items():
        src = task[node] if inner is None else task[node][inner]
        old[key] = src[sub]
    return old


def test_a_run_config_stored_before_the_evaluators_reads_as_today(tmp_path):
    from omegaconf import OmegaConf

    from tests.conftest import compose_config
    from unipad.app.config_checks import model_config_diff
    from unipad.artifacts.run_folder import upgrade_run_config

    for overrides, moved in [
        (["task=detection", "task.evaluator.attribute_rule=default", "task.pictures.bev.every_n_epochs=3"],
         {"attribute_rule": ("evaluator", "attribute_rule", None), "eval_config": ("evaluator", "eval_config", None),
          "quick_metric_distance": ("evaluator", "quick_metric_distance", None),
          "quick_metric_score": ("evaluator", "quick_metric_score", None),
          "plot_every_n_epochs": ("pictures", "every_n_epochs", "bev")}),
        (["task=segmentation", "task.unet.decoder_blocks=2", "task.evaluator.devkit_eval=false",
          "task.head.hidden_channels=8"],
         {"decoder_channels": ("unet", "decoder_channels", None), "decoder_blocks": ("unet", "decoder_blocks", None),
          "results_dir": ("evaluator", "results_dir", None), "devkit_eval": ("evaluator", "devkit_eval", None),
          "plot_every_n_epochs": ("pictures", "every_n_epochs", "seg"),
          "head_hidden": ("head", "hidden_channels", None), "head_dropout": ("head", "dropout", None)}),
        ([], {}),
    ]:
        now = OmegaConf.to_container(compose_config(["preset=test", *overrides], run_dir=tmp_path), resolve=True)
        old = {**now, "task": _old_form(now["task"], moved)}
        up = upgrade_run_config(old)
        assert up["task"] == now["task"], overrides
        assert old["task"] == _old_form(now["task"], moved)  # the input is left as it was
        assert upgrade_run_config(now) is now and model_config_diff(old, now) == []  # a resume accepts it


def test_a_run_config_naming_moved_modules_reads_as_today(tmp_path):
    """A run stored before the package was grouped by layer names its checkpoint plugin, callbacks and logger by
    their old modules: read today, each ``_target_`` names the module that holds the class now (it imports)."""
    import importlib

    from unipad.artifacts.run_folder import upgrade_run_config

    old = {"trainer": {"plugins": [{"_target_": "unipad.checkpoint_io.AtomicCheckpointIO"}], "max_epochs": 2},
           "callbacks": {"last": {"_target_": "unipad.artifacts.checkpoint_io.LatestCheckpoint", "every": 1},
                         "best": {"_target_": "unipad.run.best_checkpoint", "monitor": None}},
           "logger": {"csv": {"_target_": "unipad.csv_logger.AppendingCSVLogger"}},
           "task": {"_target_": "unipad.tasks.pretrain.PretrainTask", "evaluator": {"_target_": "x.Y"}}}
    up = upgrade_run_config(old)
    targets = [up["trainer"]["plugins"][0]["_target_"], up["callbacks"]["last"]["_target_"],
               up["callbacks"]["best"]["_target_"], up["logger"]["csv"]["_target_"]]
    assert targets == ["unipad.callbacks.checkpointing.AtomicCheckpointIO", "unipad.callbacks.checkpointing.LatestCheckpoint",
                       "unipad.app.run.best_checkpoint", "unipad.loggers.csv_logger.AppendingCSVLogger"]
    for t in targets:
        module, _, name = t.rpartition(".")
        assert hasattr(importlib.import_module(module), name), t
    assert old["trainer"]["plugins"][0]["_target_"] == "unipad.checkpoint_io.AtomicCheckpointIO"  # input unchanged
    assert up["callbacks"]["last"]["every"] == 1 and up["task"] is old["task"]


def test_the_weights_digest_names_the_weights_not_the_file(tmp_path):
    """Two exports of the same weights (other config, other metrics: another file) share a digest; one changed value,
    dtype, shape or part name changes it (a study names the pre-training a fine-tune read by it)."""
    from unipad.artifacts.export import weights_digest, write_export

    g = torch.Generator().manual_seed(0)
    parts = {"enc": {"w": torch.randn(3, 4, generator=g), "scale": torch.tensor(2.0), "empty": torch.zeros(0)},
             "head": {"b": torch.randn(5, generator=g).to(torch.bfloat16)}}

    def digest(name, p, config=None):
        return weights_digest(write_export(tmp_path / f"{name}.pt", p, config))

    same = digest("a", parts)
    assert digest("b", parts, {"paths": {"run_dir": "/elsewhere"}}) == same
    assert (tmp_path / "a.pt").read_bytes() != (tmp_path / "b.pt").read_bytes()
    nudged = {**parts, "enc": {**parts["enc"], "w": parts["enc"]["w"].clone()}}
    nudged["enc"]["w"][2, 3] += 1e-6
    changed = [nudged,
               {**parts, "head": {"b": parts["head"]["b"].float()}},  # dtype
               {**parts, "enc": {**parts["enc"], "w": parts["enc"]["w"].reshape(4, 3)}},  # shape
               {"encoder": parts["enc"], "head": parts["head"]}]  # part name
    assert len({same, *(digest(f"c{i}", p) for i, p in enumerate(changed))}) == 1 + len(changed)
