"""The bad-input catalogue (docs/bad_input.md): every case ends with one ``error:`` line, exit code 2, nothing half written.

Each case is run through ``unipad.app.run.guarded_train`` (what ``python train.py`` calls), a few through the CLI
in a subprocess. Config cases fail before anything is built; data cases at the data module's setup or at the
first bad sample; checkpoint / hand-off cases when the file is opened.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra.errors import ConfigCompositionException, MissingConfigException
from hydra.utils import instantiate

from tests.conftest import ROOT, compose_config
from unipad.app.run import EXIT_BAD_INPUT, guarded_train
from unipad.artifacts.checkpoint import atomic_torch_save
from unipad.artifacts.export import FORMAT_VERSION
from unipad.artifacts.run_folder import STUB_ENTRIES

pytestmark = pytest.mark.slow

QUICK = ["logger=none", "callbacks.render_maps=null", "validate_before_fit=false", "trainer.enable_progress_bar=false",
         "threads=1"]
NUSCENES = ["data=nuscenes", "data.train_transforms=[]"]  # + preset/test/data_nuscenes


@dataclass
class Case:
    """One catalogue row: overrides (``{root}``, ``{tmp}`` are filled in), an optional breaker, the expected message."""

    id: str
    overrides: list[str]
    message: str  # regex the one line after "error: " must match (re.search)
    breaker: Callable[[Path, Path], None] | None = None  # (nuScenes root copy, tmp) -> None
    nuscenes: bool = False
    cli: bool = False
    extra: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------- breakers
def _lidar(root: Path, scene: int = 0, frame: int = 0) -> Path:
    return sorted((root / "samples" / "LIDAR_TOP").glob(f"syn-0-{scene:05d}__*.pcd.bin"))[frame]


def _jpg(root: Path, cam: str = "CAM_BACK", scene: int = 0, frame: int = 0) -> Path:
    return sorted((root / "samples" / cam).glob(f"syn-0-{scene:05d}__*.jpg"))[frame]


def _empty_lidar(root, tmp):
    _lidar(root).write_bytes(b"")


def _nan_points(root, tmp):
    p = _lidar(root)
    pts = np.fromfile(p, np.float32).reshape(-1, 5)
    pts[7, 1], pts[9, 0] = np.nan, np.inf
    pts.tofile(p)


def _truncated_lidar(root, tmp):
    p = _lidar(root)
    p.write_bytes(p.read_bytes()[:-7])


def _missing_jpg(root, tmp):
    _jpg(root).unlink()


def _unreadable_jpg(root, tmp):
    _jpg(root).write_bytes(b"this is not a JPEG")


def _small_jpg(root, tmp):
    import cv2

    cv2.imwrite(str(_jpg(root)), np.zeros((16, 28, 3), np.uint8))  # half the size sample_data records


def _calibration(value):
    def breaker(root, tmp):
        path = root / "v1.0-mini" / "calibrated_sensor.json"
        rows = json.loads(path.read_text())
        first = next(r for r in rows if r["camera_intrinsic"])
        path.write_text(json.dumps([dict(r, camera_intrinsic=value) if r["token"] == first["token"] else r
                                    for r in rows]))
    return breaker


def _truncated_ckpt(root, tmp):
    cfg = compose_config(["preset=test", *QUICK], run_dir=tmp / "src")
    task = instantiate(cfg.task)
    path = tmp / "broken.ckpt"
    torch.save({"state_dict": task.state_dict(), "global_step": 1}, path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _export(mutate: Callable[[dict], None]):
    """A hand-off file whose lidar_encoder part is the right one after ``mutate``."""

    def breaker(root, tmp):
        cfg = compose_config(["preset=test"], run_dir=tmp / "src")
        sd = {k: v.clone() for k, v in instantiate(cfg.encoder).state_dict().items()}
        mutate(sd)
        atomic_torch_save({"format_version": FORMAT_VERSION, "parts": {"lidar_encoder": sd}, "config": {},
                           "metrics": {}, "unipad_version": "0"}, tmp / "export.pt")
    return breaker


def _drop_first_key(sd):
    del sd[min(sd)]


def _reshape_first_weight(sd):
    k = next(k for k in sorted(sd) if k.endswith("weight") and sd[k].ndim >= 2)
    sd[k] = torch.zeros(*[s + 1 for s in sd[k].shape])


def _truncated_export(root, tmp):
    _export(lambda sd: None)(root, tmp)
    path = tmp / "export.pt"
    path.write_bytes(path.read_bytes()[:5000])


def _run_dir_is_a_file(root, tmp):
    (tmp / "run").write_text("not a folder")


def _negative_size(root, tmp):
    path = root / "v1.0-mini" / "sample_annotation.json"
    rows = json.loads(path.read_text())
    rows[0]["size"] = [-1.0, 4.0, 1.5]
    path.write_text(json.dumps(rows))


def _lidarseg_label_250(root, tmp):
    path = sorted((root / "lidarseg" / "v1.0-mini").glob("*.bin"))[0]
    labels = np.fromfile(path, np.uint8)
    labels[3] = 250
    labels.tofile(path)


def _version_dir_removed(root, tmp):
    shutil.rmtree(root / "v1.0-mini")


CASES = [
    # ---- config values (checked before anything is built)
    Case("mask_ratio_above_1", ["mask.ratio=1.5"], r"^mask\.ratio=1\.5: expected a value in \(0, 1\)$"),  # CLI: test_pretrain.py
    Case("mask_ratio_zero", ["mask.ratio=0"], r"^mask\.ratio=0: expected a value in \(0, 1\)$"),
    Case("threads_beyond_the_machine", ["threads=100000"], r"^threads=100000: expected 1\.\.\d+ intra-op threads"),
    *([] if torch.cuda.is_available() else  # (a machine with a GPU runs it)
      [Case("gpu_without_cuda", ["trainer.accelerator=gpu"], r"^trainer\.accelerator=gpu: torch sees no CUDA device")]),
    Case("image_mask_on_lidar", ["mask=image_patches"], r"^mask=image_patches masks camera images: the LiDAR branch"),
    Case("progress_bar_not_a_choice", ["trainer.enable_progress_bar=maybe"],
         r"^trainer\.enable_progress_bar=maybe: expected true, false or auto$"),
    Case("required_value_missing", ["data=nuscenes"], r"^data\.root: a value is required \(the config has '\?\?\?'\); "
         r"set data\.root=\.\.\.$"),
    Case("voxel_size_not_dividing_range", ["grid.voxel_size=[3.0,2.0,1.5]"],
         r"^grid\..*voxel_size.*3\.0.*"),
    Case("rays_per_view_zero", ["budget.rays_per_view=0"], r"^budget\.rays_per_view=0: expected a positive number"),
    Case("rays_per_frame_negative", ["budget.rays_per_frame=-8"], r"^budget\.rays_per_frame=-8: expected a positive"),
    Case("label_fraction_zero", ["data.label_fraction=0"], r"^data\.label_fraction=0: expected a number in \(0, 1\]$"),
    Case("label_fraction_above_1", ["data.label_fraction=1.5"], r"^data\.label_fraction=1\.5: expected a number"),
    Case("resume_value", ["resume=yes"], r"^resume=yes: expected auto or false"),
    Case("checkpoint_period_negative", ["checkpoint_every_n_steps=-1"], r"^checkpoint_every_n_steps=-1: expected"),
    Case("guard_max_consecutive_zero", ["guard.max_consecutive=0"], r"^guard\.max_consecutive=0: expected an integer"),
    Case("precision_unknown", ["trainer.precision=8-mixed"], r"^trainer\.precision=8-mixed: expected one of 32-true"),
    Case("batch_size_zero", ["data.batch_size=0"], r"^data\.batch_size=0: expected an integer >= 1$"),
    Case("pc_range_nan", ["grid.pc_range=[nan,-32,-3,32,32,3]"], r"^grid\.pc_range\[0\]=nan: expected a finite number$"),
    Case("voxel_size_not_a_number", ["grid.voxel_size=[a,2,1.5]"],
         r"^grid\.voxel_size\[0\]=a: expected a finite number > 0$"),
    Case("voxel_size_inf", ["grid.voxel_size=[2,inf,1.5]"], r"^grid\.voxel_size\[1\]=inf: expected a finite number > 0$"),
    Case("seed_not_a_number", ["seed=abc"], r"^seed=abc: expected an integer in \[0, 4294967295\]$", cli=True),
    Case("seed_negative", ["seed=-1"], r"^seed=-1: expected an integer in \[0, 4294967295\]$"),
    Case("threads_not_a_number", ["threads=abc"], r"^threads=abc: expected an integer >= 1 or null$"),
    Case("threads_negative", ["threads=-1"], r"^threads=-1: expected an integer >= 1 or null$"),
    Case("max_memory_not_a_number", ["budget.max_memory_gb=abc"], r"^budget\.max_memory_gb=abc: expected a number of GiB"),
    Case("ray_budget_beyond_memory_budget", ["budget.rays_per_frame=2000000", "budget.max_memory_gb=8"],
         r"^budget\.rays_per_frame=2000000, budget\.rays_per_view=32: the render head would need ~66\.8 GiB \(1 frames "
         r"x 2000000 rays x 25 samples x 1\.4 KiB\), more than budget\.max_memory_gb=8 \(8\.0 GiB\)", cli=True),
    Case("rays_per_frame_nan", ["budget.rays_per_frame=nan"], r"^budget\.rays_per_frame=nan: expected a positive number"),
    Case("rays_per_view_not_a_number", ["budget.rays_per_view=abc"], r"^budget\.rays_per_view=abc: expected a positive"),
    Case("n_samples_not_a_number", ["renderer.n_samples=abc"], r"^renderer\.n_samples=abc: expected a positive integer$"),
    Case("n_importance_fractional", ["renderer.n_importance=1.5"], r"^renderer\.n_importance=1\.5: expected an integer"),
    Case("loss_weight_nan", ["task.loss_weights.depth=nan"], r"^task\.loss_weights\.depth=nan: expected a finite non"),
    Case("batch_size_nan", ["data.batch_size=nan"], r"^data\.batch_size=nan: expected an integer >= 1$"),
    Case("mask_ratio_not_a_number", ["mask.ratio=abc"], r"^mask\.ratio=abc: expected a value in \(0, 1\)$"),
    Case("max_steps_zero", ["trainer.max_steps=0"], r"^trainer\.max_steps=0: nothing would train"),
    Case("run_dir_not_writable", [], r"^paths\.run_dir=.*/run: cannot write the run folder \(FileExistsError: ",
         breaker=_run_dir_is_a_file),
    # ---- checkpoints
    Case("ckpt_path_missing", ["ckpt_path={tmp}/nope.ckpt"], r"^ckpt_path=.*nope\.ckpt: checkpoint file not found$"),
    Case("ckpt_path_last_without_checkpoint", ["ckpt_path=last"], r"^ckpt_path=last: no checkpoint at .*last\.ckpt"),
    Case("ckpt_path_truncated", ["ckpt_path={tmp}/broken.ckpt"],
         r"^ckpt_path=.*broken\.ckpt: cannot read the checkpoint \(RuntimeError: PytorchStreamReader failed ", breaker=_truncated_ckpt, cli=True),
    # ---- stage hand-off (task=segmentation loads pretrained= at build time)
    Case("pretrained_missing", ["task=segmentation", "pretrained={tmp}/none.pt"], r"^task\.pretrained=.*none\.pt: file not found$"),
    Case("pretrained_truncated", ["task=segmentation", "pretrained={tmp}/export.pt"],
         r"^task\.pretrained=.*export\.pt: truncated or corrupt file of 5000 bytes", breaker=_truncated_export),
    Case("pretrained_missing_keys", ["task=segmentation", "pretrained={tmp}/export.pt"],
         r"^task\.pretrained=.*export\.pt: part 'lidar_encoder' has 1 missing and 0 shape-mismatched keys",
         breaker=_export(_drop_first_key)),
    Case("pretrained_mismatched_shapes", ["task=segmentation", "pretrained={tmp}/export.pt"],
         r"^task\.pretrained=.*export\.pt: part 'lidar_encoder' has 0 missing and 1 shape-mismatched keys",
         breaker=_export(_reshape_first_weight)),
    # ---- nuScenes-format data (the synthetic world exported by unipad.data.synthetic.export_nuscenes)
    Case("nuscenes_root_without_version_folder", ["data.root={root}"], r"no table folder 'v1\.0-mini'",
         breaker=_version_dir_removed, nuscenes=True, cli=True),
    Case("nuscenes_wrong_version", ["data.root={root}", "data.version=v1.0-trainval"],
         r"no table folder 'v1\.0-trainval' for data\.version=v1\.0-trainval \(found: v1\.0-mini\)", nuscenes=True),
    Case("nuscenes_empty_lidar_frame", ["data.root={root}"], r"LIDAR_TOP/.*\.pcd\.bin: empty LiDAR file",
         breaker=_empty_lidar, nuscenes=True),
    Case("nuscenes_truncated_pcd_bin", ["data.root={root}"], r"\.pcd\.bin: truncated LiDAR file of \d+ bytes",
         breaker=_truncated_lidar, nuscenes=True),
    Case("nuscenes_nan_points", ["data.root={root}"], r"^/.*LIDAR_TOP/.*\.pcd\.bin: LiDAR file contains NaN or Inf$",
         breaker=_nan_points, nuscenes=True, extra=["data.num_workers=1"]),  # found at load, in a worker process
    Case("nuscenes_negative_box_size", ["data.root={root}"],
         r"^v1\.0-mini/sample_annotation\.json token \S+: size \[-1\.0, 4\.0, 1\.5\]: expected width, length, height > 0",
         breaker=_negative_size, nuscenes=True),
    Case("nuscenes_lidarseg_label_not_a_category", ["data.root={root}"],
         r"lidarseg/v1\.0-mini/\S+\.bin: label 250 at point 3 \(1 points\) is not a lidarseg index of the data set's "
         r"category\.json$", breaker=_lidarseg_label_250, nuscenes=True),
    Case("nuscenes_missing_jpg", ["data.root={root}"], r"CAM_BACK/.*\.jpg: missing camera image",
         breaker=_missing_jpg, nuscenes=True),
    Case("nuscenes_unreadable_jpg", ["data.root={root}"], r"CAM_BACK/.*\.jpg: unreadable image",
         breaker=_unreadable_jpg, nuscenes=True),
    Case("nuscenes_image_size_vs_calibration", ["data.root={root}"],
         r"\.jpg: image is 28x16, sample_data says width x height = 56x32", breaker=_small_jpg, nuscenes=True),
    Case("nuscenes_singular_intrinsics", ["data.root={root}"], r"calibrated_sensor\.json.*is singular",
         breaker=_calibration([[0, 0, 0], [0, 0, 0], [0, 0, 1]]), nuscenes=True),
    Case("nuscenes_wrong_shape_intrinsics", ["data.root={root}"],
         r"calibrated_sensor\.json.*camera_intrinsic of shape \[2, 2\]: expected a finite 3x3 matrix",
         breaker=_calibration([[1, 0], [0, 1]]), nuscenes=True),
]


@pytest.fixture(scope="module")
def nuscenes_root(tmp_path_factory) -> Path:
    from unipad.data.synthetic.export_nuscenes import export_nuscenes
    from unipad.data.synthetic.world import SyntheticWorld

    world = SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=128, n_objects=10)
    return export_nuscenes(tmp_path_factory.mktemp("ns") / "root", world, seed=0, train_scenes=1, val_scenes=1,
                           frames_per_scene=2)


def _prepare(case: Case, tmp_path: Path, nuscenes_root: Path | None) -> tuple[list[str], Path]:
    root = tmp_path / "root"
    if case.nuscenes:
        shutil.copytree(nuscenes_root, root)
    if case.breaker is not None:
        case.breaker(root, tmp_path)
    overrides = ["preset=test", *QUICK, *case.extra]
    if case.nuscenes:
        overrides += [*NUSCENES, f"data.cache_dir={tmp_path / 'cache'}"]
    overrides += [o.format(root=root, tmp=tmp_path) for o in case.overrides]
    return overrides, tmp_path / "run"


def _nothing_half_written(run: Path) -> None:
    assert not (run / "pretrained.pt").exists()
    assert not list(run.rglob("*.ckpt")) and not list(run.rglob("*.tmp"))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_line_exit_2(case, tmp_path, capsys, request):
    ns = request.getfixturevalue("nuscenes_root") if case.nuscenes else None
    overrides, run = _prepare(case, tmp_path, ns)
    with pytest.raises(SystemExit) as e:
        guarded_train(compose_config(overrides, run_dir=run))
    assert e.value.code == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert re.search(case.message, err[0][len("error: "):]), err[0]
    _nothing_half_written(run)


CLI_CASES = [c for c in CASES if c.cli]


@pytest.mark.parametrize("case", CLI_CASES, ids=[c.id for c in CLI_CASES])
def test_bad_input_on_the_command_line(case, tmp_path, request):
    ns = request.getfixturevalue("nuscenes_root") if case.nuscenes else None
    overrides, run = _prepare(case, tmp_path, ns)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "train.py", *overrides, f"hydra.run.dir={run}"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 2, out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), lines[-5:]
    assert re.search(case.message, lines[0][len("error: "):]), lines[0]
    _nothing_half_written(run)
    left = sorted(p.name for p in run.iterdir()) if run.exists() else []
    assert not left or set(left) - STUB_ENTRIES, f"the refused run left a stub folder: {left}"


def test_a_huge_ray_budget_is_refused_within_the_memory_budget(tmp_path):
    """Unguarded, 2M rays per frame took the whole machine (24 GB) until the OOM killer ended the process."""
    import resource

    out = subprocess.run([sys.executable, "train.py", "preset=test", *QUICK, "budget.rays_per_frame=2000000",
                          f"hydra.run.dir={tmp_path / 'run'}", f"paths.run_dir={tmp_path / 'run'}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 2 and "the render head would need ~66.8 GiB" in out.stderr
    peak_gib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # the largest child so far
    assert peak_gib < 3.0, peak_gib
    _nothing_half_written(tmp_path / "run")


def test_resume_with_a_changed_model_is_refused_and_leaves_the_run_folder(tmp_path, capsys):
    run = tmp_path / "run"
    guarded_train(compose_config(["preset=test", *QUICK], run_dir=run))
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(SystemExit) as e:
        guarded_train(compose_config(["preset=test", *QUICK, "resume=auto", "encoder.channels=[16,32]"], run_dir=run))
    assert e.value.code == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(r"^error: ckpt_path=.*last\.ckpt: the checkpoint was trained with another model "
                                       r"\(encoder\.channels: \[8, 16\] -> \[16, 32\]\)", err[0]), err
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before  # config.yaml included


# ----- composition errors: Hydra answers before unipad runs (see docs/bad_input.md)
@pytest.mark.parametrize(
    ("override", "exc", "first_line"),
    [
        ("renderer=foo", MissingConfigException, "In 'train': Could not find 'renderer/foo'"),
        ("trainer.max_step=3", ConfigCompositionException, "Could not override 'trainer.max_step'."),
    ],
)
def test_unknown_option_or_key_names_it(override, exc, first_line, tmp_path):
    with pytest.raises(exc) as e:
        compose_config(["preset=test", override], run_dir=tmp_path / "run")
    assert str(e.value).splitlines()[0] == first_line
    if exc is MissingConfigException:
        assert "Available options in 'renderer'" in str(e.value) and "neus" in str(e.value)


# ----- reliability round 3: a budget that trains nothing, a hand-off file with NaN weights
def _nan_first_weight(sd):
    k = next(k for k in sorted(sd) if k.endswith("weight") and sd[k].is_floating_point())
    sd[k][(0,) * sd[k].ndim] = float("nan")


ROUND3_CASES = [
    Case("frozen_random_stem", ["modality=camera", "encoder=convnext_pico", "encoder.frozen_stages=0"],
         r"^encoder\.frozen_stages=0 freezes the stem and stages 0\.\.0 at their random initialisation "
         r"\(encoder\.init=random, pretrained=null\): give encoder\.init=file"),
    Case("max_epochs_zero", ["trainer.max_epochs=0"], r"^trainer\.max_epochs=0: nothing would train and no export "
         r"would be written; expected a positive number of epochs \(or -1 = unlimited\)$"),
    Case("pretrained_non_finite", ["task=segmentation", "pretrained={tmp}/export.pt"],
         r"^task\.pretrained=.*export\.pt: part 'lidar_encoder': non-finite weights \(NaN/Inf\) in \['levels\.0\.0\."
         r"bn1\.weight'\]; refusing to load them$", breaker=_export(_nan_first_weight)),
]


@pytest.mark.parametrize("case", ROUND3_CASES, ids=[c.id for c in ROUND3_CASES])
def test_bad_input_round3_is_one_line_exit_2(case, tmp_path, capsys, request):
    test_bad_input_is_one_line_exit_2(case, tmp_path, capsys, request)


def test_max_epochs_zero_on_the_command_line(tmp_path):
    test_bad_input_on_the_command_line(next(c for c in ROUND3_CASES if c.id == "max_epochs_zero"), tmp_path, None)


def test_a_typo_in_a_group_value_is_named_by_train_py(tmp_path):
    out = subprocess.run([sys.executable, "train.py", "modality=lidr", f"hydra.run.dir={tmp_path}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 2 and out.stderr.strip() == (
        "error: unknown modality 'lidr'; did you mean lidar? (camera, fusion, lidar)"), out.stderr


# ----- reliability round 3, data side: a cache built before the tables changed, bad tables, empty keyframes
def _negative_size_after_caching(root, tmp):
    """Issue 35: the cache (keyed by the data root only) hid the bad size until the first devkit evaluation."""
    from unipad.data.nuscenes import prepare

    prepare.ensure_infos(root, "v1.0-mini", None, str(tmp / "cache"), 0, "error", progress=False)
    _negative_size(root, tmp)


def _table(name: str, content: bytes):
    def breaker(root, tmp):
        (root / "v1.0-mini" / f"{name}.json").write_bytes(content)
    return breaker


def _points_outside_the_volume(root, tmp):
    for p in sorted((root / "samples" / "LIDAR_TOP").glob("syn-0-00000__*.pcd.bin")):  # every train keyframe
        pts = np.fromfile(p, np.float32).reshape(-1, 5)
        pts[:, 0] += 1000.0
        pts.tofile(p)


DATA_CASES = [
    Case("nuscenes_negative_box_size_after_caching", ["data.root={root}"],
         r"^v1\.0-mini/sample_annotation\.json token \S+: size \[-1\.0, 4\.0, 1\.5\]: expected width, length, height > 0",
         breaker=_negative_size_after_caching, nuscenes=True),
    Case("nuscenes_empty_table", ["data.root={root}"],
         r"^data\.root=\S+/root: table v1\.0-mini/sample\.json is empty \(0 bytes\); expected a JSON list of records$",
         breaker=_table("sample", b""), nuscenes=True),
    Case("nuscenes_malformed_table", ["data.root={root}"],
         r"^data\.root=\S+/root: table v1\.0-mini/scene\.json holds a JSON dict; expected a list of records$",
         breaker=_table("scene", b"{}"), nuscenes=True),
    Case("nuscenes_no_point_inside_the_volume", ["data.root={root}"],
         r"^/\S+/LIDAR_TOP/\S+\.pcd\.bin: sample \S+: no LiDAR point left after the transforms \(point range / "
         r"augmentation\); expected points inside the volume$", breaker=_points_outside_the_volume, nuscenes=True),
]


@pytest.mark.parametrize("case", DATA_CASES, ids=[c.id for c in DATA_CASES])
def test_bad_data_round3_is_one_line_exit_2(case, tmp_path, capsys, request):
    test_bad_input_is_one_line_exit_2(case, tmp_path, capsys, request)

