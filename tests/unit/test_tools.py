"""The command-line tools' argument handling (eval.py / predict.py) and the optional wandb logger."""
from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT
from unipad.app.cli import parse_bool, parse_float, split_args
from unipad.app.predict import frame_name, parse_frames


def test_split_args_separates_own_names_from_overrides():
    own, rest = split_args("eval", ["ckpt=a.pt", "data.root=/x", "out=o", "+k=1"], ["ckpt", "out"], ["ckpt"])
    assert own == {"ckpt": "a.pt", "out": "o"} and rest == ["data.root=/x", "+k=1"]
    with pytest.raises(ValueError, match=r"^eval: ckpt= is required"):
        split_args("eval", ["out=o"], ["ckpt", "out"], ["ckpt"])
    with pytest.raises(ValueError, match=r"argument 'ckpt' is not name=value"):
        split_args("eval", ["ckpt"], ["ckpt"], ["ckpt"])


def test_bool_and_float_arguments():
    assert parse_bool("world", "true") and not parse_bool("world", "0")
    with pytest.raises(ValueError, match=r"^world=maybe: expected true or false$"):
        parse_bool("world", "maybe")
    assert parse_float("score", "0.25") == 0.25 and parse_float("score", None) is None
    for bad in ("nan", "inf", "high"):
        with pytest.raises(ValueError, match=rf"^score={bad}: expected a finite number$"):
            parse_float("score", bad)


def test_frames_selection():
    assert parse_frames(None, 3) == [0] and parse_frames("all", 3) == [0, 1, 2]
    assert parse_frames("2,0", 3) == [2, 0] and parse_frames(1, 3) == [1] and parse_frames("[0,1]", 3) == [0, 1]
    with pytest.raises(ValueError, match=r"^frames=0,7: index 7 is outside the validation set's 2 frames \(0\.\.1\)$"):
        parse_frames("0,7", 2)
    with pytest.raises(ValueError, match=r"^frames=a: expected 'all'"):
        parse_frames("a", 2)


def test_frame_names():
    assert frame_name({"sample_token": "abc", "scene": "scene-0061", "frame": 1}, 0) == "scene-0061_frame001"
    assert frame_name({"scene": "syn-0-10000", "frame": 3}, 0) == "syn-0-10000_frame003"
    assert frame_name({"sample_token": "abc"}, 0) == "abc"
    assert frame_name({}, 12) == "val00012"


def test_a_score_outside_0_1_is_refused_before_loading(tmp_path):
    from unipad.app.predict import predict

    with pytest.raises(ValueError, match=r"^score=5\.0: expected a detection-score threshold in \[0, 1\]$"):
        predict(tmp_path / "missing.pt", score=5.0)


def test_repeated_frames_are_refused():
    with pytest.raises(ValueError, match=r"^frames=0,2,0: index 0 is listed twice"):
        parse_frames("0,2,0", 3)


def test_predicted_box_plys_hold_the_boxes_over_the_points(tmp_path):
    from tests.unit.data.test_world_export import read_ply
    from unipad.app.predict import write_box_plys
    from unipad.data.transforms import box_corners

    points = np.array([[1.0, 2.0, 0.0], [3.0, -1.0, 0.5]], np.float32)
    gt = np.array([[5.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3]])
    pred = np.array([[5.2, 0.1, 0.0, 4.1, 2.0, 1.5, 0.25], [-8.0, 3.0, 0.2, 0.8, 0.8, 1.7, 1.0]])
    labels, scores = np.array([0, 8]), np.array([0.9, 0.4])
    write_box_plys(tmp_path / "p.ply", tmp_path / "o.ply", "f", points, gt, pred, labels, scores, 0.3)
    _, el = read_ply(tmp_path / "p.ply")
    v, e = el["vertex"], el["edge"]
    assert len(v) == 16 and len(e) == 28 and e["vertex2"].max() == 15
    np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], 1), box_corners(pred).reshape(-1, 3), atol=1e-5)
    np.testing.assert_allclose(v["score"], np.repeat(scores, 8), atol=1e-6)
    assert list(v["label"][::8]) == [0, 8]
    _, el = read_ply(tmp_path / "o.ply")
    v, e = el["vertex"], el["edge"]
    assert len(v) == 2 + 24 and len(e) == 42
    np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], 1)[:2], points)
    np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], 1)[2:10], box_corners(gt)[0], atol=1e-5)
    assert e["vertex1"][:14].min() == 2 and e["vertex1"][14:].min() == 10  # gt edges, then the predictions'
    assert (v["green"][2:10] == 200).all() and (v["red"][10:] == 230).all() and (v["red"][:2] == 160).all()


def test_wandb_logger_without_the_package_is_one_line(monkeypatch, tmp_path):
    from unipad.loggers import wandb_logger as wl

    monkeypatch.setattr(wl.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ValueError, match=r"^the wandb package is not installed \(logger=wandb\); pip install wandb"):
        wl.wandb_logger(save_dir=str(tmp_path))


@pytest.mark.skipif(importlib.util.find_spec("wandb") is None, reason="the optional wandb package is not installed")
def test_wandb_logger_is_offline_by_default(tmp_path, monkeypatch):
    from unipad.loggers.wandb_logger import wandb_logger

    monkeypatch.setenv("WANDB_SILENT", "true")
    logger = wandb_logger(save_dir=str(tmp_path))
    logger.log_metrics({"val/loss": 1.0}, step=0)
    logger.experiment.finish()
    assert list((tmp_path / "wandb").glob("offline-run-*"))


def test_progress_bar_auto_follows_the_terminal(monkeypatch):
    import sys

    from unipad.app.run import progress_bar

    monkeypatch.setattr(sys.stdout, "isatty", lambda: False, raising=False)
    assert progress_bar("auto") is False and progress_bar(True) is True and progress_bar(False) is False
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True, raising=False)
    assert progress_bar("auto") is True
    with pytest.raises(ValueError, match=r"^trainer\.enable_progress_bar=maybe: expected true, false or auto$"):
        progress_bar("maybe")


@pytest.mark.parametrize("override, message", [
    ("renderer=foo", r"^In 'train': Could not find 'renderer/foo'; expected one of gaussian, neus, .*volsdf$"),
    ("trainer.max_step=3", r"^Could not override 'trainer.max_step'. To append to your config use \+trainer"),
])
def test_the_tools_compose_errors_are_one_line(override, message):
    from tests.conftest import CONF
    from unipad.app.cli import compose_train

    with pytest.raises(ValueError, match=message):
        compose_train(CONF)([override])


def test_the_tools_answer_help_and_bad_arguments_without_torch():
    """``--help`` and a malformed argument need neither torch nor Lightning (5-14 s of imports before)."""
    code = ("import runpy, sys, contextlib, io\n"
            "for tool, argv in [('eval', ['--help']), ('predict', ['--help']), ('prepare_data', ['--help']),\n"
            "                   ('eval', ['nonsense']), ('predict', ['nonsense'])]:\n"
            "    main = runpy.run_path(tool + '.py', run_name='tool')['main']\n"
            "    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
            "        code = main(argv)\n"
            "    assert code == (0 if argv == ['--help'] else 2), (tool, argv, code)\n"
            "print(sorted(m for m in ('torch', 'lightning') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_tools_drop_lightnings_own_console_handler():
    """After the job's imports, Lightning's records reach only the root's handler (one format, no doubled line)."""
    import logging

    from unipad.app.cli import _one_console_format

    lightning_log = logging.getLogger("lightning")
    lightning_log.addHandler(logging.StreamHandler(sys.stderr))  # what ``import lightning`` adds
    _one_console_format()
    assert not [h for h in lightning_log.handlers if getattr(h, "stream", None) is sys.stderr]
