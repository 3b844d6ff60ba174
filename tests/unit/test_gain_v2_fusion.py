"""The gain study's fusion_merged jobs at preset=test sizes (the quick study): a camera and a LiDAR detector built
from the study's own job overrides merge (the official ``merge_exports ... --prefer last``) and load into its fusion
model with every part; at the old sizes (no kind_overrides: the camera lift 8 wide, the LiDAR dense stage 16) the
fusion model refuses the merge."""
import sys

import pytest
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate

from tests.conftest import ROOT, compose_config

sys.path.insert(0, str(ROOT / "benchmarks"))
import gain_v2

PARTS = {"camera_encoder": "cam", "fpn": "cam", "view_transform": "cam", "lidar_encoder": "lidar",
         "lidar_dense_encoder": "lidar", "projection": "lidar", "head": "lidar"}


def jobs_of(cfg, work):
    """The scratch arm at 5 %, replicate 0: (camera detector, LiDAR detector, merge, fusion fine-tune) jobs."""
    jobs = {j.name: j for j in gain_v2.plan(cfg, ["fusion_merged"], {s: {0.05: 2} for s in cfg["studies"]}, work, [])}
    merge = jobs[gain_v2.merge_name(cfg, "fusion_merged", "scratch", 0.05, 0)]
    return (*(jobs[n] for n in merge.merged_from), merge, jobs["fusion_merged/scratch_f5_r0"])


def task_of(job, tmp_path):
    """The job's model (its task, as train.py builds it from the job's overrides); a fine-tune loads its start."""
    torch.manual_seed(len(job.name))
    return instantiate(compose_config(job.overrides, run_dir=tmp_path / "cfg").task)


def export(task, path):
    """What the run's export callback writes (callbacks/export_stage.py): every part of export_modules()."""
    from unipad.artifacts.export import export_pretrained

    export_pretrained(path, task.export_modules(), config={})


@pytest.fixture(scope="module")
def lidar_export(tmp_path_factory):
    """The quick study's LiDAR detector (kind_overrides leave it alone: the same at the old sizes)."""
    tmp = tmp_path_factory.mktemp("lidar")
    _, lidar, _, _ = jobs_of(gain_v2.load_study("quick"), tmp)
    task = task_of(lidar, tmp)
    export(task, tmp / lidar.name / "finetuned.pt")
    return tmp, lidar, task


def test_the_studys_camera_and_lidar_detectors_merge_and_load_whole_into_its_fusion_model(tmp_path, lidar_export):
    from unipad.artifacts import merge_exports

    work, lidar_job, lidar = lidar_export
    cfg = gain_v2.load_study("quick")
    cam_job, lidar_again, merge, fusion = jobs_of(cfg, work)
    assert lidar_again.overrides == lidar_job.overrides and cam_job.study == "cam_det"
    cam = task_of(cam_job, tmp_path)
    export(cam, work / cam_job.name / "finetuned.pt")
    assert merge_exports.main(merge.overrides) == 0  # the merge job's argv, as run_jobs runs it
    fused = task_of(fusion, tmp_path)  # pretrained=<merged.pt> pretrained_parts=all, strict
    assert sorted(fused.loaded_parts) == sorted(PARTS)
    report = fused.handoff_report
    assert not any(report.missing.values()) and not any(report.unexpected.values()), report.summary()
    got, origin = fused.export_modules(), {"cam": cam.export_modules(), "lidar": lidar.export_modules()}
    assert set(got) == set(PARTS)
    for part, side in PARTS.items():  # camera parts from the camera detector; LiDAR, projection, head from LiDAR
        want = origin[side][part].state_dict()
        assert all(torch.equal(v, want[k]) for k, v in got[part].state_dict().items()), part


def test_at_the_old_sizes_the_merge_does_not_fit_the_fusion_model(tmp_path, lidar_export):
    from unipad.artifacts import merge_exports

    work, _, _ = lidar_export
    cfg = gain_v2.load_study("quick")
    cfg.pop("kind_overrides")  # the camera lift at the preset's own width (8), the LiDAR dense stage at 16
    cam_job, _, merge, fusion = jobs_of(cfg, work)
    assert not any(o.startswith("fpn.") for o in cam_job.overrides)
    export(task_of(cam_job, tmp_path), work / cam_job.name / "finetuned.pt")
    assert merge_exports.main(merge.overrides) == 0
    with pytest.raises(InstantiationException, match="part 'lidar_dense_encoder' has 0 missing and [1-9][0-9]* "
                       "shape-mismatched"):  # the dense stage: 16 channels in the detector, 8 (the lift's) in fusion
        task_of(fusion, tmp_path)
