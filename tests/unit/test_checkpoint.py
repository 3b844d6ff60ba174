import os

import pytest
import torch
from torch import nn

from unipad.artifacts.checkpoint import atomic_torch_save, export_pretrained, load_pretrained, read_pretrained


def _net(seed=0):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4), nn.Linear(4, 2))


def test_export_and_load_roundtrip(tmp_path):
    src = {"lidar_encoder": _net(0), "projection": nn.Conv3d(2, 2, 3)}
    path = export_pretrained(tmp_path / "pretrained.pt", src, {"grid": {"voxel_size": [1, 1, 1]}}, {"val/loss": 1.0})
    dst = {"lidar_encoder": _net(1), "projection": nn.Conv3d(2, 2, 3)}
    report = load_pretrained(path, dst, parts=["lidar_encoder"])
    assert report.loaded == ["lidar_encoder"] and report.missing["lidar_encoder"] == []
    for k, v in src["lidar_encoder"].state_dict().items():
        assert torch.equal(v, dst["lidar_encoder"].state_dict()[k])
    assert not torch.equal(src["projection"].weight, dst["projection"].weight)  # not selected
    assert read_pretrained(path)["config"]["grid"]["voxel_size"] == [1, 1, 1]


def test_missing_keys_fail_unless_not_strict(tmp_path):
    path = export_pretrained(tmp_path / "p.pt", {"lidar_encoder": nn.Linear(3, 4)}, None)
    bigger = {"lidar_encoder": nn.Sequential(nn.Linear(3, 4))}  # keys "0.weight" vs "weight"
    with pytest.raises(ValueError, match="missing"):
        load_pretrained(path, bigger)
    report = load_pretrained(path, bigger, strict=False)
    assert report.missing["lidar_encoder"] == ["0.bias", "0.weight"]
    assert report.unexpected["lidar_encoder"] == ["bias", "weight"]
    assert "missing" in report.summary()


def test_keys_a_module_names_optional_are_new_at_fine_tuning_not_missing(tmp_path):
    path = export_pretrained(tmp_path / "p.pt", {"view_transform": nn.Sequential(nn.Linear(3, 4))}, None)

    class WithConvs(nn.Module):  # like a view transform whose volume convs exist only at fine-tuning
        handoff_optional_prefixes = ("convs.",)

        def __init__(self):
            super().__init__()
            self.add_module("0", nn.Linear(3, 4))
            self.convs = nn.Linear(4, 4)

    report = load_pretrained(path, {"view_transform": WithConvs()})  # strict: passes
    assert report.fresh["view_transform"] == ["convs.bias", "convs.weight"] and report.missing["view_transform"] == []
    assert "new at fine-tuning" in report.summary()
    WithConvs.handoff_optional_prefixes = ()
    with pytest.raises(ValueError, match="2 missing"):
        load_pretrained(path, {"view_transform": WithConvs()})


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


def test_atomic_save_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "x.pt"
    atomic_torch_save({"v": 1}, path)

    class Boom:
        def __reduce__(self):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        atomic_torch_save({"v": Boom()}, path)
    assert torch.load(path)["v"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["x.pt"]  # no temp file left behind
    assert os.path.getsize(path) > 0


# ----- reliability round 3: temp files of dead writers, non-finite files on load, output = input, signals
def _dead_pid() -> int:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    return int(proc.stdout)  # exited and reaped: no process has this pid now (pids are not reused at once)


def test_remove_stale_temps_keeps_a_live_writers_files(tmp_path):
    from unipad.artifacts.checkpoint import atomic_path, remove_stale_temps

    dead = _dead_pid()
    names = {
        "dead": f".pretrained.pt.{dead}.k2x_9q.tmp",
        "dead_with_suffix": f".summary.json.{dead}.ab12cd.tmp.json",
        "legacy": ".last.ckpt.abc123.tmp",  # an older unipad's name, without the pid: stale
        "live": f".pretrained.pt.{os.getpid()}.zz99.tmp",
        "other": "notes.tmp",  # not an atomic writer's temp file
        "target": "pretrained.pt",
    }
    for name in names.values():
        (tmp_path / name).write_bytes(b"")
    assert remove_stale_temps(tmp_path, "last.ckpt") == [tmp_path / names["legacy"]]  # only that target's
    removed = remove_stale_temps(tmp_path)
    assert sorted(p.name for p in removed) == sorted([names["dead"], names["dead_with_suffix"]])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([names["live"], names["other"], names["target"]])
    with atomic_path(tmp_path / "metrics.json") as tmp:  # the writers name their pid
        assert tmp.name.startswith(f".metrics.json.{os.getpid()}.") and tmp.name.endswith(".tmp.json")
        tmp.write_text("{}")
        assert remove_stale_temps(tmp_path) == [] and tmp.exists()
    assert remove_stale_temps(tmp_path / "missing") == []


def test_every_reader_refuses_non_finite_weights_naming_file_part_and_keys(tmp_path):
    from unipad.artifacts.checkpoint_io import AtomicCheckpointIO
    from unipad.app.evaluate import read_saved

    good = export_pretrained(tmp_path / "p.pt", {"lidar_encoder": _net(0)}, {"task": {}})
    payload = torch.load(good, weights_only=False)
    sd = payload["parts"]["lidar_encoder"]
    for k in ("0.weight", "0.bias", "1.weight", "2.weight"):
        sd[k] = sd[k].clone().fill_(float("nan"))
    bad = tmp_path / "bad.pt"
    torch.save(payload, bad)
    msg = "part 'lidar_encoder': non-finite weights (NaN/Inf) in ['0.weight', '0.bias', '1.weight'] and 1 more; " \
          "refusing to load them"
    with pytest.raises(ValueError) as e:
        load_pretrained(bad, {"lidar_encoder": _net(1)})
    assert str(e.value) == f"pretrained={bad}: {msg}"
    with pytest.raises(ValueError) as e:
        read_saved(bad)
    assert str(e.value) == f"ckpt={bad}: {msg}"
    ckpt = tmp_path / "last.ckpt"
    torch.save({"state_dict": {"w": torch.tensor([1.0, float("inf")]), "n": torch.tensor([3])},
                "unipad_config": {"task": {}}}, ckpt)
    for read in (AtomicCheckpointIO().load_checkpoint, read_saved):
        with pytest.raises(ValueError, match=r"^(ckpt_path|ckpt)=.*last\.ckpt: non-finite weights \(NaN/Inf\) in "
                                             r"\['w'\]; refusing to load them$"):
            read(ckpt)


def test_merge_exports_refuses_out_equal_to_an_input_and_non_finite_inputs(tmp_path, capsys):
    from unipad.artifacts.merge_exports import main

    cam = export_pretrained(tmp_path / "cam.pt", {"camera_encoder": nn.Linear(2, 3)}, None)
    lid = export_pretrained(tmp_path / "lid.pt", {"lidar_encoder": nn.Linear(4, 3)}, None)
    before = lid.read_bytes()
    assert main([str(cam), str(lid), "--out", str(lid)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        (f"error: --out={lid}: the same file as the input {lid}; expected another path (writing it would replace the "
         "input)")]
    assert lid.read_bytes() == before
    payload = torch.load(cam, weights_only=False)
    payload["parts"]["camera_encoder"]["weight"][0, 0] = float("nan")
    torch.save(payload, cam)
    assert main([str(cam), str(lid), "--out", str(tmp_path / "fused.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [(f"error: pretrained={cam}: part 'camera_encoder': non-finite weights (NaN/Inf) in ['weight']; "
                    "refusing to load them")]
    assert not (tmp_path / "fused.pt").exists()


def test_graceful_stop_records_the_first_signal_and_a_second_stops_at_once():
    import signal

    from unipad.artifacts.checkpoint_io import GracefulStop, TrainingInterrupted

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    stop = GracefulStop()
    stop.install()
    try:
        assert signal.getsignal(signal.SIGTERM) == stop._handle
        os.kill(os.getpid(), signal.SIGINT)  # handled in the main thread before the next bytecode
        assert stop.signum == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before  # given back
    finally:
        stop.restore()
    e = TrainingInterrupted(signal.SIGTERM, 7)
    assert (str(e), e.exit_code) == ("interrupted by SIGTERM at step 7; resume with resume=auto", 143)
    assert TrainingInterrupted(signal.SIGINT, 0).exit_code == 130
