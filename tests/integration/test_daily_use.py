"""Commands the docs give, run as written: ``predict.py world=true`` on the README's detection recipe
(``data=synthetic_nuscenes``), TensorBoard's Open3D plugin and docs/data.md's ``import open3d as o3d`` on a machine
without the system libusb, the sweeps' collate lines; and the progress lines of a run that is not on a terminal."""
from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

from unipad.sweeps import collate
from tests.conftest import ROOT
from unipad.data import open3d_import
from unipad.app.predict import world_sample

pytestmark = pytest.mark.slow
QUICK = ["preset=test", "logger=none", "callbacks.render_maps=null", "validate_before_fit=false", "threads=1"]
# the hook's source, and the name the build installs it under (a .pth only in site-packages)
PTH = ROOT / "unipad" / "data" / "open3d_libusb_hook.pth.in"
NAME = "unipad_open3d_libusb.pth"
PROGRESS = re.compile(r"\] epoch 1/1 step 1/1 loss \d\S* lr \S+ \d+\.\d\d s/step ETA \S+$", re.MULTILINE)
# run in a child: drop the hook the venv's own install may have put on sys.meta_path, make the system libusb
# "missing" (the soname the preload tries first), then process the .pth the way site does at start-up
NO_SYSTEM_LIBUSB = """
import sys, site
sys.meta_path[:] = [f for f in sys.meta_path if getattr(f, "__name__", "") != "UnipadOpen3DHook"]
import unipad.data.open3d_import as oi
oi.SYSTEM_LIBUSB = "libusb-unipad-test-missing.so.0"
site.addsitedir(sys.argv[1])
assert sys.meta_path[0].__name__ == oi.HOOK_NAME, sys.meta_path
"""
BUNDLED_LOADED = """
maps = open("/proc/self/maps").read()
assert oi._libusb_package_path() in maps, "the bundled libusb was not loaded"
hooks = [f for f in sys.meta_path if getattr(f, "__name__", "") == oi.HOOK_NAME]
assert len(hooks) == 1 and hooks[0].fired, hooks  # it acted once and is inert now
"""


def _run(*args: str, cwd: Path = ROOT, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          check=False)


@pytest.fixture(scope="module")
def det_run(tmp_path_factory):
    """The README's detection recipe at preset=test through train.py (stdout piped: not a terminal)."""
    run = tmp_path_factory.mktemp("daily") / "det"
    out = _run("train.py", *QUICK, "task=detection", "data=synthetic_nuscenes", "data.frames_per_scene=1",
               f"hydra.run.dir={run}", f"paths.output_dir={run.parent}")  # the export too stays in the temp folder
    assert out.returncode == 0, out.stderr[-3000:]
    return run, out.stdout


@pytest.fixture(scope="module")
def predicted(det_run):
    """``python predict.py ckpt=RUN/finetuned.pt frames=0 world=true``, its main run in this process."""
    run, _ = det_run
    spec = importlib.util.spec_from_file_location("predict_script", ROOT / "predict.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main([f"ckpt={run / 'finetuned.pt'}", "frames=0", "world=true", "score=0.0"]) == 0
    return run / "predict_finetuned"


# ----------------------------------------------------------------------------- 1. predict.py world=true


def test_predict_world_true_on_a_synthetic_nuscenes_detection_run(predicted):
    (boxes_file,) = predicted.glob("scene-*_frame000_boxes.json")  # named by scene and frame, not by token
    rows = json.loads(boxes_file.read_text())
    (index_file,) = (predicted / "world").glob("syn-0-10000_frame000_index.json")  # val scene 10000, frame 0
    index = json.loads(index_file.read_text())
    assert {"points", "scenery", "objects", "boxes"} <= {p.name.split("_lidar_")[-1][:-4]
                                                         for p in (predicted / "world").glob("*.ply")}
    # the world's frame is the sample's: the same ground-truth boxes in the same LiDAR frame
    gt = np.array(sorted(r["translation"] for r in rows["ground_truth"]))
    world = np.array(sorted(b["box"][:3] for b in index["boxes"]))
    assert len(gt) > 0 and gt.shape == world.shape
    np.testing.assert_allclose(gt, world, atol=1e-3)


def test_world_sample_maps_nuscenes_frames_through_the_export_and_refuses_others(tmp_path):
    assert world_sample(object(), {"seed": 3, "scene_index": 10001, "frame": 2}) == (3, 10001, 2)
    (tmp_path / "export_info.json").write_text(json.dumps({"seed": 5, "scenes": [
        {"name": "scene-0103", "scene_index": 10000}, {"name": "scene-0061", "scene_index": 0}]}))
    dm = type("DM", (), {"root": str(tmp_path)})()
    assert world_sample(dm, {"scene": "scene-0103", "frame": 1, "sample_token": "t"}) == (5, 10000, 1)
    with pytest.raises(ValueError, match=r"world=true: scene 'scene-0999' of frame t is not in .*export_info\.json "
                                         r"\(scenes: scene-0061, scene-0103\)"):
        world_sample(dm, {"scene": "scene-0999", "frame": 0, "sample_token": "t"})
    with pytest.raises(ValueError, match=r"world=true: frame t carries no synthetic-world .*expected data=synthetic"):
        world_sample(type("DM", (), {"root": str(tmp_path / "none")})(), {"scene": "x", "frame": 0,
                                                                           "sample_token": "t"})


# ----------------------------------------------------------------------------- 2./3. open3d without system libusb


def test_both_wheels_install_the_open3d_hook_at_the_top_of_site_packages(tmp_path):
    pytest.importorskip("setuptools")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "unipad", "callbacks"):  # a copy: no build/ left in the checkout
        (shutil.copytree if (ROOT / name).is_dir() else shutil.copy)(ROOT / name, src / name)
    for kind in ("wheel", "editable"):  # what `pip install .` and `pip install -e .` (make install) install
        out = _run("-c", f"import sys; from setuptools import build_meta; build_meta.build_{kind}(sys.argv[1])",
                   str(tmp_path / "dist"), cwd=src)
        assert out.returncode == 0, out.stderr[-3000:]
    wheels = sorted((tmp_path / "dist").glob("unipad-*.whl"))
    assert len(wheels) == 2 and any("editable" in w.name for w in wheels)
    for wheel in wheels:
        with zipfile.ZipFile(wheel) as zf:
            assert zf.read(NAME) == PTH.read_bytes(), wheel.name  # at the wheel root = site-packages
            (record,) = [n for n in zf.namelist() if n.endswith(".dist-info/RECORD")]
            assert f"\n{NAME}," in "\n" + zf.read(record).decode(), wheel.name  # uninstall removes it


def test_tensorboard_plugins_load_without_the_system_libusb(tmp_path):
    shutil.copy(PTH, tmp_path / NAME)
    script = NO_SYSTEM_LIBUSB + """
from tensorboard import default
names = [p.__name__ for p in default.get_dynamic_plugins()]  # where `tensorboard --logdir` crashed
assert "Open3DPlugin" in names, names
""" + BUNDLED_LOADED
    out = _run("-c", script, str(tmp_path))
    assert out.returncode == 0, out.stderr[-3000:]


def test_docs_open3d_snippet_runs_as_written_without_the_system_libusb(predicted, tmp_path):
    text = (ROOT / "docs" / "data.md").read_text()
    (snippet,) = [b for b in re.findall(r"```python\n(.*?)```", text, re.DOTALL) if "import open3d as o3d" in b]
    first, rest = snippet.split("\n", 1)
    assert first == "import open3d as o3d" and "DIR/syn-0-00000_frame000_lidar_" in rest
    rest = rest.replace("DIR/syn-0-00000_frame000", str(predicted / "world" / "syn-0-10000_frame000"))
    shutil.copy(PTH, tmp_path / NAME)
    # the snippet as written; only the viewer (it needs a display) is replaced by a check of what it is given
    script = NO_SYSTEM_LIBUSB + first + """
def draw_geometries(geoms):
    assert [type(g).__name__ for g in geoms] == ["PointCloud", "TriangleMesh", "LineSet"]
    assert geoms[0].has_points() and geoms[1].has_triangles() and geoms[2].has_lines()
    print("drawn", len(geoms))
o3d.visualization.draw_geometries = draw_geometries
""" + rest + BUNDLED_LOADED
    out = _run("-c", script, str(tmp_path))
    assert out.returncode == 0 and "drawn 3" in out.stdout, out.stderr[-3000:]


def test_this_environment_has_the_hook_installed():
    """What `make install` / `pip install -e .` set up: the .pth in site-packages, and TensorBoard's plugins load."""
    installed = Path(sysconfig.get_paths()["purelib"]) / NAME
    assert installed.is_file() and installed.read_bytes() == PTH.read_bytes(), \
        f"{installed}: missing or stale; reinstall (make install, or pip install -e .)"
    out = _run("-c", "from tensorboard import default; import open3d; default.get_dynamic_plugins()")
    assert out.returncode == 0, out.stderr[-3000:]
    assert open3d_import.HOOK_NAME in PTH.read_text()


# ----------------------------------------------------------------------------- 4. sweeps' collate lines


def _sweep_task(path: Path) -> str:
    """The fine-tune task a sweep file (or its *_variant group) names."""
    texts = [path.read_text()]
    for group in re.findall(r"^\s*-\s*(\w+_variant):", texts[0], re.MULTILINE):
        texts += [p.read_text() for p in sorted((path.parent / group).glob("*.yaml"))]
    detection = ("task=detection", "experiment=paper_abl_detection_")  # the ablation sweeps name their experiment
    return "detection" if any(d in t for t in texts for d in detection) else "segmentation"


def _fake_sweep(root: Path, metrics: Path | None) -> Path:
    """Two jobs whose fine-tune stage wrote ``metrics`` (a real run's metrics.json; None: no metrics at all)."""
    for j in range(2):
        (root / str(j) / ".hydra").mkdir(parents=True)
        (root / str(j) / ".hydra" / "overrides.yaml").write_text(f"- mask.ratio=0.{j + 1}\n")
        if metrics is not None:
            (root / str(j) / "finetune").mkdir()
            shutil.copy(metrics, root / str(j) / "finetune" / "metrics.json")
    return root


def test_sweep_usage_lines_collate_a_real_detection_runs_metrics(det_run, tmp_path):
    sweep = _fake_sweep(tmp_path / "sweep", det_run[0] / "metrics.json")
    detection = 0
    for path in sorted((ROOT / "sweeps").glob("*.yaml")):
        (args,) = re.findall(r"python sweeps/collate\.py outputs/multirun/\S+ (--stage finetune --metric \S+)",
                             path.read_text())
        if _sweep_task(path) != "detection":
            assert args.endswith("val/miou"), path.name  # what the segmentation fine-tune logs
            continue
        detection += 1
        out = _run("sweeps/collate.py", str(sweep), *args.split())
        assert out.returncode == 0 and "n/a" not in out.stdout and out.stderr == "", (path.name, out.stdout, out.stderr)
    assert detection == 8


def test_collate_names_the_keys_the_jobs_have_when_no_job_has_the_metric(det_run, tmp_path):
    sweep = _fake_sweep(tmp_path / "sweep", det_run[0] / "metrics.json")
    out = _run("sweeps/collate.py", str(sweep), "--stage", "finetune", "--metric", "val/nds")
    assert out.returncode == 1 and out.stdout.count("n/a") == 2  # the table still lists both jobs as failed
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("error: --metric val/nds: in none of the 2 jobs' finetune/metrics.json (last validation); "
                           "their metric keys, closest first: val/NDS, "), line
    empty = _fake_sweep(tmp_path / "empty", None)
    out = _run("sweeps/collate.py", str(empty), "--metric", "val/depth_l1")
    assert out.returncode == 1 and out.stderr.strip() == \
        "error: no job has a metrics.json with metrics: every job failed or is still running"


def test_closest_keys_and_hint_known_answers():
    assert collate.closest_keys("val/nds", ["val/mAP", "val/NDS", "val/loss", "train/loss"])[0] == "val/NDS"
    # case-insensitive equal, then containing (though difflib rates val/iou_car 0.74 > val/miou_devkit 0.70)
    assert collate.closest_keys("val/miou", {"val/iou_car", "val/miou_devkit", "val/MIoU"}) == \
        ["val/MIoU", "val/miou_devkit", "val/iou_car"]
    jobs = [{"value": None, "keys": [f"val/k{i:02d}" for i in range(14)]}, {"value": None, "keys": None}]
    hint = collate.missing_metric_hint(jobs, "val/k05", shown=3)
    assert hint.endswith("closest first: val/k05, val/k00, val/k01, ... (11 more)"), hint
    assert collate.missing_metric_hint([{"value": 0.5, "keys": ["val/a"]}, *jobs], "val/a") is None


# ----------------------------------------------------------------------------- 5. progress lines


def test_a_run_not_on_a_terminal_logs_progress_lines(det_run):
    run, stdout = det_run
    assert PROGRESS.search(stdout), stdout[-2000:]
    assert PROGRESS.search((run / "train.log").read_text())
