"""benchmarks/gain_v2.py: the plan pairs the arms of a replicate, budgets are chosen by the doubling rule, the
study resumes job by job from its result JSON, the test scenes wait for the finished study, and the report
collates per-scene test scores into summary.json."""
import json
import re
import sys

import numpy as np
import pytest
import torch

from tests.conftest import ROOT
from unipad.artifacts.run_folder import write_metrics

sys.path.insert(0, str(ROOT / "benchmarks"))
import gain_v2
import stats


def study(tmp_path, **changes):
    cfg = gain_v2.load_study("default")
    cfg.update({"results_dir": str(tmp_path / "results"), "budgets": {0.05: 400, 0.1: 400, 0.2: 800, 1.0: 800},
                **changes})
    gain_v2.check_study(cfg, "test")
    return cfg


def value(overrides, key):
    hits = [o.split("=", 1)[1] for o in overrides if o.split("=", 1)[0] == key]
    assert len(hits) == 1, (key, overrides)
    return hits[0]


def test_plan_pairs_the_arms_of_each_replicate(tmp_path):
    cfg = study(tmp_path)
    budgets, _ = gain_v2.budgets_of(cfg, list(cfg["studies"]))
    jobs = gain_v2.plan(cfg, list(cfg["studies"]), budgets, tmp_path, ["threads=1"])
    n_rep, n_frac = len(cfg["replicates"]), len(cfg["fractions"])
    pres = [j for j in jobs if j.arm == "pretrain"]
    assert len(pres) == 3 * n_rep  # one per pre-training kind and replicate, shared by the LiDAR studies
    assert [j.name for j in jobs[:2]] == ["init2d/spark2d", "init2d/semantic2d"]  # camera_init: the 2D stages first
    merges = [j for j in jobs if j.arm == "merge"]  # the merged fusion study: one merge per fine-tune of it
    assert len(merges) == n_frac * n_rep * 3
    assert len(jobs) == 2 + len(pres) + len(merges) + len(cfg["studies"]) * n_frac * n_rep * 3
    assert len({value(j.overrides, "seed") for j in pres}) == n_rep
    for j in pres:  # camera and fusion pre-trainings start from SparK; the LiDAR one has no image encoder
        want = "<init2d/spark2d>" if "lidar" not in j.name else None
        assert ("encoder.weights=" + str(want) in j.protocol) == (want is not None), j.protocol
        if want:
            assert value(j.overrides, "encoder.weights") == str(tmp_path / "init2d/spark2d/pretrained.pt")
    by = {(j.study, j.arm, j.fraction, j.replicate): j for j in jobs if j.study is not None}
    dev_seed = cfg["world"]["dev"]["seed"]
    for (name, arm, f, rep), j in by.items():
        if cfg["studies"][name]["kind"] == "fusion_merged":
            continue  # from its merges, not a pre-training: test_a_merged_fusion_study_...
        r = cfg["replicates"][rep]
        scratch = by[(name, "scratch", f, rep)]
        assert value(j.overrides, "seed") == str(r["finetune_seed"])
        assert value(j.overrides, "data.subset_seed") == str(r["subset_seed"])
        assert value(j.overrides, "data.seed") == str(dev_seed)
        assert value(j.overrides, "data.label_fraction") == f"{f:g}"
        # same data, seed, augmentation and recipe in every arm; only the init and (scratch_cm) the steps differ
        init = ("pretrained=", "trainer.max_steps=", "encoder.init=", "encoder.weights=")
        same = [o for o in j.protocol if not o.startswith(init)]
        assert same == [o for o in scratch.protocol if not o.startswith(init)]
        camera = cfg["studies"][name]["kind"] in ("cam_det", "fusion_det")
        # one volume width: the camera lift at the LiDAR dense stage's (kind_overrides), so the detectors merge
        assert ("fpn.out_channels=64" in j.protocol) == camera
        if arm != "unipad" and camera:  # scratch arms start their image encoder from the supervised 2D stand-in
            assert value(j.protocol, "encoder.weights") == "<init2d/semantic2d>"
            assert value(j.overrides, "encoder.init") == "stage"
        else:
            assert not any(o.startswith("encoder.") for o in j.protocol)
        steps = budgets[name][f] + (cfg["pretrain_steps"] if arm == "scratch_cm" else 0)
        assert value(j.overrides, "trainer.max_steps") == str(steps) and j.steps == steps
        if arm == "unipad":
            pre = f"pretrain/{cfg['studies'][name]['pretrain']}_r{rep}"
            assert j.after == pre and value(j.overrides, "pretrained") == str(tmp_path / pre / "pretrained.pt")
        else:
            assert value(j.overrides, "pretrained") == "null" and j.after is None
        if cfg["studies"][name]["augment_lidar"]:
            assert value(j.overrides, "augment_lidar") == "official_finetune"
    assert value(by[("lidar_det_uvtr", "unipad", 0.05, 0)].overrides, "head") == "uvtr"
    # the hash is the protocol's: not the machine's paths or thread count, but every protocol value
    other = gain_v2.plan(cfg, ["seg"], budgets, tmp_path / "elsewhere", [])
    assert {j.name: j.config_hash for j in other} == {j.name: j.config_hash for j in jobs if j.name in
                                                        {o.name for o in other}}
    cfg["replicates"][0]["subset_seed"] = 999
    changed = {j.name: j.config_hash for j in gain_v2.plan(cfg, ["seg"], budgets, tmp_path, [])}
    assert changed["seg/scratch_f5_r0"] != by[("seg", "scratch", 0.05, 0)].config_hash
    assert changed["seg/scratch_f5_r1"] == by[("seg", "scratch", 0.05, 1)].config_hash


@pytest.mark.parametrize("curve, want", [
    ({100: 0.20, 200: 0.21}, (100, True)),                       # doubling moves it 5 %: converged at 100
    ({100: 0.20, 200: 0.30}, (None, False)),                     # +50 %: needs 400
    ({100: 0.20, 200: 0.30, 400: 0.32}, (200, True)),
    ({100: 0.1, 200: 0.2, 400: 0.3, 800: 0.4, 1600: 0.5}, (1600, False)),  # never converged within max
])
def test_budget_is_the_smallest_whose_doubling_moves_the_metric_less_than_tolerance(curve, want):
    assert gain_v2.select_budget(curve, 100, 1600, 0.10) == want


def test_select_budgets_runs_the_scratch_arm_on_validation_and_writes_the_curve(tmp_path, monkeypatch):
    cfg = study(tmp_path, budgets="select", fractions=[0.05], budget_search={"start": 100, "max": 800,
                                                                             "tolerance": 0.1})
    ran = []

    def fake(name, overrides, run_dir, log):
        steps = int(value(overrides, "trainer.max_steps"))
        ran.append((name, value(overrides, "pretrained"), value(overrides, "data.seed")))
        return {"val/miou_devkit": {100: 0.2, 200: 0.3, 400: 0.31}[steps]}, 1.0

    monkeypatch.setattr(gain_v2, "run_job", fake)
    rec = gain_v2.select_budgets(cfg, ["seg"], tmp_path / "work", [], lambda m: None)
    assert [n for n, _, _ in ran] == ["seg/budget_f5_b100", "seg/budget_f5_b200", "seg/budget_f5_b400"]
    assert all(p == "null" and s == str(cfg["world"]["dev"]["seed"]) for _, p, s in ran)
    assert rec["seg"]["0.05"]["selected"] == 200 and rec["seg"]["0.05"]["converged"]
    saved = json.loads(gain_v2.budgets_file(cfg, "seg").read_text())
    assert saved["0.05"]["curve"] == [[100, 0.2], [200, 0.3], [400, 0.31]]
    steps, records = gain_v2.budgets_of(cfg, ["seg"])
    assert steps == {"seg": {0.05: 200}} and records["seg"]["0.05"]["converged"] is True


def fake_export(run_dir, name, value=0.0):
    """What a finished job leaves for the jobs that read it: its export (a pre-training's pretrained.pt)."""
    from unipad.artifacts.export import write_export

    file = "pretrained.pt" if name.startswith(("pretrain/", "init2d/")) else "finetuned.pt"
    return write_export(run_dir / file, {"encoder": {"w": torch.full((2,), float(value))}}, None)


def test_the_study_resumes_job_by_job_and_refuses_a_changed_protocol(tmp_path, monkeypatch):
    cfg = study(tmp_path, fractions=[0.05], budgets={0.05: 400})
    jobs = gain_v2.plan(cfg, ["seg"], {"seg": {0.05: 400}}, tmp_path / "work", [])
    calls, interrupt = [], [True]

    def fake(name, overrides, run_dir, log):
        calls.append(name)
        if len(calls) == 3 and interrupt and interrupt.pop():
            raise SystemExit("error: interrupted")
        if len(calls) == 1:  # the run's metrics.json: its training time over all invocations
            run_dir.mkdir(parents=True)
            write_metrics(run_dir / "metrics.json", [{"val/loss": 1.0, "epoch": 0, "step": 600}], train_s=5.0)
        fake_export(run_dir, name)
        return {"val/miou_devkit": 0.5, "val/loss": 1.0}, 2.0

    monkeypatch.setattr(gain_v2, "run_job", fake)
    with pytest.raises(SystemExit):
        gain_v2.run_jobs(cfg, jobs, lambda m: None)
    with pytest.raises(SystemExit, match="not finished"):  # test scenes wait for the whole study
        gain_v2.score_test(cfg, jobs, None, lambda m: None)
    res = json.loads(gain_v2.result_path(cfg, jobs[0]).read_text())
    assert res["config_hash"] == jobs[0].config_hash and res["wall_s"] == 2.0 and res["steps"] == 600
    assert res["train_s"] == 5.0 and json.loads(gain_v2.result_path(cfg, jobs[1]).read_text())["train_s"] is None
    assert res["metrics"]["val/miou_devkit"] == 0.5
    calls.clear()
    gain_v2.run_jobs(cfg, jobs, lambda m: None)
    assert calls == [j.name for j in jobs[2:]]  # the two finished ones are not rerun
    cfg["replicates"][0]["finetune_seed"] = 7
    with pytest.raises(SystemExit, match="config hash"):
        gain_v2.run_jobs(cfg, gain_v2.plan(cfg, ["seg"], {"seg": {0.05: 400}}, tmp_path / "work", []),
                         lambda m: None)


def test_report_collates_per_scene_test_scores_into_the_summary(tmp_path, monkeypatch):
    cfg = study(tmp_path, fractions=[0.05, 1.0], budgets={0.05: 400, 1.0: 800}, bootstrap={"n": 200, "seed": 0})
    cfg["studies"] = {"lidar_det_centre": cfg["studies"]["lidar_det_centre"]}
    jobs = gain_v2.plan(cfg, ["lidar_det_centre"], {"lidar_det_centre": {0.05: 400, 1.0: 800}}, tmp_path, [])
    monkeypatch.setattr(gain_v2, "run_job", lambda n, o, d, log: ({"val/NDS": 0.3, "val/mAP": 0.2}, 1.0))
    plotted = []  # matplotlib costs seconds: the plot's input is checked instead
    monkeypatch.setattr(gain_v2, "plot_label_efficiency", lambda summary, path: plotted.append(summary))
    gain_v2.run_jobs(cfg, jobs, lambda m: None)
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 0.3, size=24)
    gain = {"scratch": 0.0, "scratch_cm": 0.02, "unipad": 0.05}
    from unipad.artifacts.checkpoint import write_json
    for j in jobs:
        if j.arm == "pretrain":
            continue
        if j.fraction == 0.05 and j.replicate == 2 and j.arm == "scratch":
            continue  # one test score missing: that fraction's rows wait
        nds = base + gain[j.arm] + 0.01 * j.replicate
        scenes = {f"scene-{i:04d}": {"NDS": float(v), "mAP": float(v) / 2, "AP_car": 0.5} for i, v in enumerate(nds)}
        write_json(gain_v2.result_path(cfg, j, test=True),
                   {"job": j.name, "config_hash": gain_v2.result_hash(cfg, j, test=True), "per_scene": scenes,
                    "pooled": {"val/NDS": float(nds.mean()), "val/mAP": float(nds.mean()) / 2}})
    summary = gain_v2.report(cfg, ["lidar_det_centre"], jobs, {"lidar_det_centre": None})
    s = summary["lidar_det_centre"]
    assert s["primary"]["mean_diff"] is None and s["primary"]["status"] == "test scenes not scored"
    assert s["scratch_converged"] is None  # budgets declared, not selected
    rows = {(r["control"], r["fraction"], r["metric"]): r for r in s["secondary"]}
    assert rows[("scratch", 1.0, "NDS")]["mean_diff"] == pytest.approx(0.05)
    assert rows[("scratch", 1.0, "NDS")]["pooled_mean_diff"] == pytest.approx(0.05)
    assert rows[("scratch", 1.0, "NDS")]["ci95"] == pytest.approx([0.05, 0.05])
    assert rows[("scratch_cm", 1.0, "NDS")]["mean_diff"] == pytest.approx(0.03)
    assert rows[("scratch", 1.0, "mAP")]["mean_diff"] == pytest.approx(0.025)
    adj, _ = stats.holm([r["p"] for r in s["secondary"]])
    assert [r["p_holm"] for r in s["secondary"]] == pytest.approx(adj)
    # the missing score arrives: the primary endpoint is scored
    j = next(j for j in jobs if (j.arm, j.fraction, j.replicate) == ("scratch", 0.05, 2))
    nds = base + 0.02
    write_json(gain_v2.result_path(cfg, j, test=True), {"job": j.name, "config_hash": gain_v2.result_hash(cfg, j, True),
                                                        "pooled": {},
               "per_scene": {f"scene-{i:04d}": {"NDS": float(v), "mAP": 0.0, "AP_car": 0.5} for i, v in enumerate(nds)}})
    p = gain_v2.report(cfg, ["lidar_det_centre"], jobs, {"lidar_det_centre": None})["lidar_det_centre"]["primary"]
    assert p["mean_diff"] == pytest.approx(0.05) and p["n_replicates"] == 3 and p["n_scenes"] == 24
    assert p["ci95"] == pytest.approx([0.05, 0.05]) and "NDS at 5 % labels" in p["endpoint"]
    on_disk = json.loads((tmp_path / "results" / "summary.json").read_text())["lidar_det_centre"]
    assert on_disk["primary"]["mean_diff"] == pytest.approx(0.05)
    curve = plotted[-1]["lidar_det_centre"]["label_efficiency"]
    assert curve["unipad"]["0.05"]["mean"] == pytest.approx(base.mean() + 0.06)
    assert curve["unipad"]["0.05"]["ci95"][0] < curve["unipad"]["0.05"]["mean"] < curve["unipad"]["0.05"]["ci95"][1]
    assert "**primary**" in (tmp_path / "results" / "report.md").read_text()
    # a test score belongs to its test world: another test world makes it stale
    cfg["world"]["test"]["seed"] += 1
    with pytest.raises(SystemExit, match="config hash"):
        gain_v2.read_result(cfg, j, test=True)
    assert gain_v2.read_result(cfg, j) is not None  # the fine-tune itself is still finished


def test_pretext_arms_add_their_own_pretraining_and_rows_against_scratch_and_unipad(tmp_path, monkeypatch):
    cfg = study(tmp_path, fractions=[0.05], budgets={0.05: 400}, bootstrap={"n": 200, "seed": 0})
    cfg["studies"] = {"seg": {**cfg["studies"]["seg"], "pretext_arms": ["occupancy", "mae"]}}
    gain_v2.check_study(cfg, "test")
    jobs = gain_v2.plan(cfg, ["seg"], {"seg": {0.05: 400}}, tmp_path, [])
    pres = {j.name: j for j in jobs if j.arm == "pretrain"}
    assert set(pres) == {f"pretrain/pretrain_lidar{p}_r{r}" for p in ("", "_occupancy", "_mae") for r in range(3)}
    render, occ = pres["pretrain/pretrain_lidar_r0"], pres["pretrain/pretrain_lidar_occupancy_r0"]
    assert occ.protocol == render.protocol + ["pretext=occupancy"]  # same seed, data and steps; only the objective
    fine = {(j.arm, j.replicate): j for j in jobs if j.arm != "pretrain"}
    assert fine[("mae", 1)].after == "pretrain/pretrain_lidar_mae_r1"
    assert value(fine[("mae", 1)].overrides, "pretrained") == str(tmp_path / "pretrain/pretrain_lidar_mae_r1/pretrained.pt")
    same = lambda j: [o for o in j.protocol if not o.startswith("pretrained=")]
    assert same(fine[("mae", 1)]) == same(fine[("unipad", 1)]) == same(fine[("scratch", 1)])
    # the report: each objective against scratch and against rendering (unipad)
    monkeypatch.setattr(gain_v2, "run_job", lambda n, o, d, log: ({"val/miou_devkit": 0.3}, 1.0))
    monkeypatch.setattr(gain_v2, "plot_label_efficiency", lambda summary, path: None)
    gain_v2.run_jobs(cfg, jobs, lambda m: None)
    from unipad.artifacts.checkpoint import write_json
    gain = {"scratch": 0.0, "scratch_cm": 0.01, "unipad": 0.05, "occupancy": 0.02, "mae": 0.03}
    for j in jobs:
        if j.arm != "pretrain":
            scenes = {f"scene-{i:04d}": {"miou": 0.3 + gain[j.arm] + 0.001 * i} for i in range(24)}
            write_json(gain_v2.result_path(cfg, j, test=True), {"job": j.name, "per_scene": scenes, "pooled": {},
                                                                "config_hash": gain_v2.result_hash(cfg, j, True)})
    s = gain_v2.report(cfg, ["seg"], jobs, {"seg": None})["seg"]
    rows = {(r["control"], r["treated"]): r["mean_diff"] for r in s["secondary"]}
    assert rows[("scratch", "occupancy")] == pytest.approx(0.02) and rows[("mae", "unipad")] == pytest.approx(0.02)
    assert set(s["label_efficiency"]) == {"scratch", "unipad", "scratch_cm", "occupancy", "mae"}


def test_the_contrast_arm_reads_the_supervised_2d_stage(tmp_path):
    """PPKT's frozen 2D network is camera_init's supervised stand-in: its job runs first, and the contrast
    pre-training differs from the rendering one only in the objective and that network."""
    cfg = study(tmp_path, fractions=[0.05], budgets={0.05: 400})
    cfg["studies"] = {"seg": {**cfg["studies"]["seg"], "pretext_arms": ["contrast"]}}
    gain_v2.check_study(cfg, "test")
    jobs = gain_v2.plan(cfg, ["seg"], {"seg": {0.05: 400}}, tmp_path, [])
    assert [j.name for j in jobs if j.arm == "init2d"] == ["init2d/semantic2d"] == [jobs[0].name]
    pres = {j.name: j for j in jobs if j.arm == "pretrain"}
    render, con = pres["pretrain/pretrain_lidar_r0"], pres["pretrain/pretrain_lidar_contrast_r0"]
    assert con.protocol == render.protocol + ["pretext=contrast", "task.pretext.image_net.weights=<init2d/semantic2d>"]
    assert value(con.overrides, "task.pretext.image_net.weights") == str(tmp_path / "init2d/semantic2d/pretrained.pt")


@pytest.mark.parametrize("arm, message", [
    ("depth", r"'depth': expected one of \['occupancy', 'mae', 'contrast'\] for pretrain_lidar"),
    ("contrast", "contrast: its frozen 2D network is camera_init's supervised stage")])
def test_a_pretext_arm_must_fit_the_studys_pretraining(tmp_path, arm, message):
    cfg = study(tmp_path)
    cfg.pop("camera_init")
    cfg["studies"]["seg"]["pretext_arms"] = [arm]
    with pytest.raises(ValueError, match=message):
        gain_v2.check_study(cfg, "test")


def test_a_merged_fusion_study_merges_each_arms_detectors_then_fine_tunes_from_all_of_it(tmp_path):
    """fusion_merged (the official fusion recipe): per fraction, replicate and arm, the merge of that arm's camera
    and LiDAR detectors of the same seeds and fraction (after both), then the fusion fine-tune from all of it."""
    cfg = study(tmp_path, fractions=[0.05, 1.0], budgets={0.05: 400, 1.0: 800})
    budgets, _ = gain_v2.budgets_of(cfg, gain_v2.with_sources(cfg, ["fusion_merged"]))
    assert set(budgets) == {"cam_det", "lidar_det_uvtr", "fusion_merged"}
    jobs = gain_v2.plan(cfg, ["fusion_merged"], budgets, tmp_path, ["threads=1"])  # its detectors' jobs come along
    at = {j.name: i for i, j in enumerate(jobs)}
    assert {j.study for j in jobs} == {None, "cam_det", "lidar_det_uvtr", "fusion_merged"}
    assert {j.name for j in jobs if j.arm == "pretrain"} == {f"pretrain/pretrain_{k}_r{r}" for k in ("camera", "lidar")
                                                            for r in range(3)}
    fusion = [j for j in jobs if j.study == "fusion_merged"]
    assert len(fusion) == 2 * 3 * 3 and {j.arm for j in fusion} == {"scratch", "unipad", "scratch_cm"}
    for j in fusion:
        tag = f"{j.arm}{gain_v2.fraction_tag(j.fraction)}_r{j.replicate}"
        cam, lidar = jobs[at[f"cam_det/{tag}"]], jobs[at[f"lidar_det_uvtr/{tag}"]]
        merge = jobs[at[f"merge/cam_det_lidar_det_uvtr_{tag}"]]
        assert at[cam.name] < at[merge.name] and at[lidar.name] < at[merge.name] < at[j.name]
        assert merge.arm == "merge" and merge.study is None and merge.merged_from == (cam.name, lidar.name)
        assert merge.protocol == ["merge_exports", f"<{cam.name}>", f"<{lidar.name}>", "--prefer", "last"]
        assert merge.overrides == [str(tmp_path / cam.name / "finetuned.pt"), str(tmp_path / lidar.name / "finetuned.pt"),
                                   "--prefer", "last", "--out", str(tmp_path / merge.name / "merged.pt")]
        assert j.after == merge.name and j.protocol[0] == "experiment=gain/default/fusion_merged"
        assert value(j.overrides, "pretrained") == str(tmp_path / merge.name / "merged.pt")
        assert value(j.protocol, "pretrained") == f"<{merge.name}>" and value(j.overrides, "pretrained_parts") == "all"
        assert not any(o.startswith("encoder.") for o in j.protocol)  # the image encoder is the merge's
        for key in ("seed", "data.subset_seed", "data.label_fraction"):  # the detectors' seeds and labelled subset
            assert value(j.overrides, key) == value(cam.overrides, key) == value(lidar.overrides, key)
        assert value(j.overrides, "fpn.out_channels") == value(cam.overrides, "fpn.out_channels") == "64"
        assert value(j.overrides, "head") == "uvtr" and "~head.tasks" in j.overrides  # the LiDAR detector's head
        assert value(j.overrides, "trainer.max_steps") == str(budgets["fusion_merged"][j.fraction]) == str(j.steps)
        if j.arm == "scratch_cm":  # its detectors ran the pre-trainings' steps already
            assert cam.steps == budgets["cam_det"][j.fraction] + cfg["pretrain_steps"]
    assert not any(o.startswith("fpn.") for j in jobs if j.study == "lidar_det_uvtr" for o in j.protocol)
    # a merge is shared by the merged studies of the same detectors
    cfg["studies"]["fusion_merged_b"] = dict(cfg["studies"]["fusion_merged"])
    both = gain_v2.plan(cfg, ["fusion_merged", "fusion_merged_b"], {**budgets, "fusion_merged_b": budgets["fusion_merged"]},
                        tmp_path, [])
    assert sum(j.arm == "merge" for j in both) == 2 * 3 * 3 and sum(j.study == "fusion_merged_b" for j in both) == 18


def test_merge_jobs_run_the_official_merge_and_resume_job_by_job(tmp_path, monkeypatch):
    import torch

    from unipad.artifacts.export import read_pretrained, write_export

    cfg = study(tmp_path, fractions=[0.05], budgets={0.05: 400}, replicates=study(tmp_path)["replicates"][:1],
                smoke=True, arms=["scratch", "unipad"])
    cfg["studies"] = {k: cfg["studies"][k] for k in ("lidar_det_uvtr", "cam_det", "fusion_merged")}
    jobs = gain_v2.plan(cfg, ["fusion_merged"], {k: {0.05: 400} for k in cfg["studies"]}, tmp_path / "work", [])
    ran = []

    def fake(name, overrides, run_dir, log):  # a detector writes its export (camera: 1.0, LiDAR: 2.0)
        ran.append(name)
        fill = 2.0 if name.startswith("lidar") else 1.0
        parts = {"head": {"w": torch.full((2,), fill)}, **({"lidar_encoder": {"w": torch.ones(1)}} if fill == 2 else
                                                          {"fpn": {"w": torch.ones(1)}})}
        if name.startswith(("lidar", "cam")):
            write_export(run_dir / "finetuned.pt", parts, {})
        return {"val/NDS": 0.3}, 1.0

    monkeypatch.setattr(gain_v2, "run_job", fake)
    merge = next(j for j in jobs if j.arm == "merge" and j.name.endswith("unipad_f5_r0"))
    with pytest.raises(SystemExit, match="not found"):  # a merge before its detectors
        gain_v2.run_jobs(cfg, [merge], lambda m: None)
    gain_v2.run_jobs(cfg, jobs, lambda m: None)
    assert [n for n in ran if n.startswith("fusion")] == ["fusion_merged/scratch_f5_r0", "fusion_merged/unipad_f5_r0"]
    payload = read_pretrained(merge.run_dir / "merged.pt")
    assert set(payload["parts"]) == {"head", "lidar_encoder", "fpn"}
    assert torch.equal(payload["parts"]["head"]["w"], torch.full((2,), 2.0))  # --prefer last: the LiDAR head
    assert payload["sources"]["fpn"].endswith("cam_det/unipad_f5_r0/finetuned.pt")
    res = json.loads(gain_v2.result_path(cfg, merge).read_text())
    assert res["config_hash"] == merge.config_hash and res["arm"] == "merge" and res["study"] is None
    ran.clear()
    stamp = (merge.run_dir / "merged.pt").stat().st_mtime_ns
    gain_v2.run_jobs(cfg, jobs, lambda m: None)
    assert ran == [] and (merge.run_dir / "merged.pt").stat().st_mtime_ns == stamp  # nothing rerun or re-merged


def test_select_budgets_of_a_merged_study_start_from_its_scratch_detectors_merged(tmp_path, monkeypatch):
    import torch

    from unipad.artifacts.export import write_export

    cfg = study(tmp_path, budgets="select", fractions=[0.05], budget_search={"start": 100, "max": 400, "tolerance": 0.1})
    cfg["studies"] = {k: cfg["studies"][k] for k in ("lidar_det_uvtr", "cam_det", "fusion_merged")}
    ran = []

    def fake(name, overrides, run_dir, log):
        ran.append(name)
        write_export(run_dir / ("pretrained.pt" if name.startswith("init2d") else "finetuned.pt"),
                     {"head": {"w": torch.ones(1)}}, {})
        steps = [int(o.split("=")[1]) for o in overrides if o.startswith("trainer.max_steps=")]
        return {"val/NDS": {100: 0.2, 200: 0.21, 400: 0.22, 800: 0.23}[steps[0]] if steps else 0.0}, 1.0

    monkeypatch.setattr(gain_v2, "run_job", fake)
    with pytest.raises(SystemExit, match="no budgets for study cam_det"):  # its detectors' budgets first
        gain_v2.select_budgets(cfg, ["fusion_merged"], tmp_path / "work", [], lambda m: None)
    assert ran == []
    rec = gain_v2.select_budgets(cfg, list(cfg["studies"]), tmp_path / "work", [], lambda m: None)
    assert rec["fusion_merged"]["0.05"]["selected"] == 100
    # one round of both detector studies (the 2D stage the camera scratch arm reads first), then their starts
    assert ran == ["init2d/semantic2d", "lidar_det_uvtr/budget_f5_b100", "lidar_det_uvtr/budget_f5_b200",
                   "cam_det/budget_f5_b100", "cam_det/budget_f5_b200",
                   "lidar_det_uvtr/scratch_f5_r0", "cam_det/scratch_f5_r0",  # replicate 0 at the chosen budgets
                   "fusion_merged/budget_f5_b100", "fusion_merged/budget_f5_b200"]
    merged = gain_v2.merge_name(cfg, "fusion_merged", "scratch", 0.05, 0)
    assert (tmp_path / "work" / merged / "merged.pt").is_file()


@pytest.mark.parametrize("change, message", [
    (lambda s: s["fusion_merged"].update(merge={"camera": "lidar_det_uvtr", "lidar": "lidar_det_uvtr"}),
     "merge.camera: 'lidar_det_uvtr': expected a cam_det study"),
    (lambda s: s["fusion_merged"].update(merge={"camera": "cam_det"}), "merge: .*expected {camera"),
    (lambda s: s["fusion_merged"].update(overrides=[]), r"head overrides \[\]: expected the LiDAR detector's"),
    (lambda s: s["fusion_merged"].update(pretrain="pretrain_fusion"), "pretrain: a fusion_merged study starts"),
    (lambda s: s.update({"cam_det": s.pop("cam_det")}),
     "merge.camera: 'cam_det': expected a cam_det study declared before fusion_merged")])
def test_a_merged_study_must_name_its_detectors_and_keep_the_lidar_head(tmp_path, change, message):
    cfg = study(tmp_path)
    change(cfg["studies"])
    with pytest.raises(ValueError, match=message):
        gain_v2.check_study(cfg, "test")
    bad = study(tmp_path)
    bad["kind_overrides"] = {"cam_dett": ["fpn.out_channels=64"]}
    with pytest.raises(ValueError, match="kind_overrides: .*expected a map"):
        gain_v2.check_study(bad, "test")


def tables_3_4(tmp_path, **changes):
    """The tables_3_4 study at declared budgets, its results under tmp_path."""
    cfg = gain_v2.load_study("tables_3_4")
    cfg.update({"results_dir": str(tmp_path / "results"), "budgets": {0.2: 800, 0.5: 400},
                **changes})
    gain_v2.check_study(cfg, "test")
    return cfg


def test_the_tables_3_4_plan_has_every_arm_of_both_tables_in_dependency_order(tmp_path):
    cfg = tables_3_4(tmp_path)
    budgets, _ = gain_v2.budgets_of(cfg, list(cfg["studies"]))
    jobs = gain_v2.plan(cfg, list(cfg["studies"]), budgets, tmp_path, ["threads=1"])
    at = {j.name: i for i, j in enumerate(jobs)}
    assert len(at) == len(jobs) == 54  # the count gain_v2_tables_3_4.yaml and docs/gain_study.md state
    stages = [j for j in jobs if j.arm == "init2d"]
    assert [j.name for j in stages] == [f"init2d/{s}" for s in ("semantic2d", "spark2d", "mono3d2d")] == [
        j.name for j in jobs[:3]]
    assert stages[2].protocol == ["experiment=pretrain2d_mono3d", "encoder=convnext_nano"]  # camera.py's job
    pres = {j.name: j for j in jobs if j.arm == "pretrain"}
    assert set(pres) == {f"pretrain/pretrain_{k}{p}_r{r}" for r in range(3)
                         for k, ps in (("lidar", ("", "_occupancy", "_mae", "_contrast")), ("camera", ("", "_depth")))
                         for p in ps}
    depth, render = pres["pretrain/pretrain_camera_depth_r1"], pres["pretrain/pretrain_camera_r1"]
    assert sorted(depth.protocol) == sorted([*render.protocol, "pretext=depth"])  # only the objective differs
    assert value(depth.protocol, "encoder.weights") == "<init2d/spark2d>"
    arms = {s: {j.arm for j in jobs if j.study == s} for s in cfg["studies"]}
    assert arms == {"lidar_det_uvtr": {"scratch", "unipad", "scratch_cm", "occupancy", "mae", "contrast"},
                    "cam_det": {"scratch", "unipad", "scratch_cm", "depth", "mono3d"}}
    by = {(j.study, j.arm, j.fraction, j.replicate): j for j in jobs if j.study}
    assert len(by) == 3 * (6 + 5)  # each study at its own fraction: the paper's 20 % (LiDAR) and 50 % (camera)
    assert {(s, f) for s, _, f, _ in by} == {("lidar_det_uvtr", 0.2), ("cam_det", 0.5)}
    for (study, arm, f, rep), j in by.items():
        scratch = by[(study, "scratch", f, rep)]
        if arm == "mono3d":  # scratch with the image encoder from the FCOS3D-style stage: only the weights differ
            assert value(j.overrides, "encoder.weights") == str(tmp_path / "init2d/mono3d2d/pretrained.pt")
            assert value(j.protocol, "encoder.weights") == "<init2d/mono3d2d>" and j.after == "init2d/mono3d2d"
            assert [o for o in j.protocol if not o.startswith("encoder.weights=")] == [
                o for o in scratch.protocol if not o.startswith("encoder.weights=")]
            assert value(j.overrides, "encoder.init") == "stage" and value(j.overrides, "pretrained") == "null"
            assert j.steps == scratch.steps == budgets[study][f]
        elif arm in ("occupancy", "mae", "contrast", "depth"):
            kind = cfg["studies"][study]["pretrain"]
            assert j.after == f"pretrain/{kind}_{arm}_r{rep}" and j.steps == budgets[study][f]
            assert value(j.overrides, "pretrained") == str(tmp_path / j.after / "pretrained.pt")
        # every job loads only what runs before it
        for o in j.protocol:
            if "=<" in o:
                assert at[o.split("=<", 1)[1].rstrip(">")] < at[j.name], (j.name, o)
    for j in pres.values():
        assert all(at[o.split("=<", 1)[1].rstrip(">")] < at[j.name] for o in j.protocol if "=<" in o)
    assert value(by[("lidar_det_uvtr", "mae", 0.2, 0)].overrides, "head") == "uvtr"


def test_the_plan_listing_counts_the_jobs_before_the_budgets_are_selected(tmp_path):
    cfg = gain_v2.load_study("tables_3_4")
    cfg["results_dir"] = str(tmp_path / "results")
    lines = gain_v2.plan_listing(cfg, list(cfg["studies"]), tmp_path)
    assert "cam_det/mono3d_f50_r0\tbudget not selected\tto run" in lines
    assert "init2d/mono3d2d\tits recipe's steps\tto run" in lines
    assert lines[-2] == "# 54 jobs: 3 2D stages, 18 pre-trainings, 33 fine-tunes"
    assert "2 to 5 scratch runs per study and fraction (2 of them)" in lines[-1]


@pytest.mark.parametrize("init_arms, message", [
    ({"mono3d": "fcos3d"}, ("studies.cam_det.init_arms: mono3d: 'fcos3d': unknown 2D stage; expected one of "
                            "['spark2d', 'semantic2d', 'mono3d2d']")),
    ({"depth": "mono3d2d"}, "studies.cam_det.init_arms: arm 'depth': expected a lower-case name that is not"),
    ({"det2d": "semantic2d"}, "det2d: 'semantic2d' is camera_init.scratch, the scratch arm's own start"),
    ({}, "studies.cam_det.init_arms: {}: expected a map")])
def test_init_arms_refuse_an_unknown_stage_or_a_clash_in_one_line(tmp_path, init_arms, message):
    cfg = tables_3_4(tmp_path)
    cfg["studies"]["cam_det"]["init_arms"] = init_arms
    with pytest.raises(ValueError, match=re.escape(message)) as e:
        gain_v2.check_study(cfg, "test")
    assert "\n" not in str(e.value)
    cfg = tables_3_4(tmp_path)
    cfg["studies"]["lidar_det_uvtr"]["init_arms"] = {"mono3d": "mono3d2d"}
    with pytest.raises(ValueError, match="init_arms: .*lidar_det has none"):
        gain_v2.check_study(cfg, "test")


def test_extends_reads_the_base_study_and_needs_its_own_results(tmp_path):
    own = "name: x\nresults_dir: r\nwork_dir: w\n"
    (tmp_path / "a.yaml").write_text(f"extends: default\n{own}fractions: [0.05]\n")
    cfg = gain_v2.load_study(str(tmp_path / "a.yaml"))
    assert cfg["fractions"] == [0.05] and cfg["world"] == gain_v2.load_study("default")["world"]
    (tmp_path / "b.yaml").write_text("extends: default\nname: x\nwork_dir: w\n")
    with pytest.raises(ValueError, match="results_dir: None: a study that extends gain_v2_default.yaml needs its own"):
        gain_v2.load_study(str(tmp_path / "b.yaml"))
    (tmp_path / "c.yaml").write_text(f"extends: d.yaml\n{own}")
    (tmp_path / "d.yaml").write_text(f"extends: c.yaml\n{own}")
    with pytest.raises(ValueError, match="extends: 'c.yaml': a cycle"):
        gain_v2.load_study(str(tmp_path / "c.yaml"))


def test_the_tables_3_4_report_prints_each_arm_beside_the_papers_row(tmp_path, monkeypatch):
    cfg = tables_3_4(tmp_path, bootstrap={"n": 200, "seed": 0})
    cfg["studies"] = {"cam_det": cfg["studies"]["cam_det"]}
    jobs = gain_v2.plan(cfg, ["cam_det"], {"cam_det": {0.5: 400}}, tmp_path, [])
    monkeypatch.setattr(gain_v2, "run_job", lambda n, o, d, log: ({"val/NDS": 0.1, "val/mAP": 0.01}, 1.0))
    monkeypatch.setattr(gain_v2, "plot_label_efficiency", lambda summary, path: None)
    gain_v2.run_jobs(cfg, jobs, lambda m: None)
    # before any test score: the primary fraction's rows with the paper's numbers beside empty cells
    gain_v2.report(cfg, ["cam_det"], jobs, {"cam_det": None})
    text = (tmp_path / "results" / "report.md").read_text()
    assert "| 50 % | mono3d | – | – | – | – | – | – | + monocular 3D detector (FCOS3D): 31.7 / 29.0 |" in text
    from unipad.artifacts.checkpoint import write_json
    gain = {"scratch": 0.0, "scratch_cm": 0.01, "unipad": 0.05, "depth": 0.02, "mono3d": 0.03}
    for j in jobs:
        if j.study:
            scenes = {f"scene-{i:04d}": {"NDS": 0.2 + gain[j.arm] + 0.001 * i, "mAP": 0.1 + gain[j.arm] / 2,
                                         "AP_car": 0.1} for i in range(24)}
            write_json(gain_v2.result_path(cfg, j, test=True), {"job": j.name, "per_scene": scenes, "pooled": {},
                                                                "config_hash": gain_v2.result_hash(cfg, j, True)})
    s = gain_v2.report(cfg, ["cam_det"], jobs, {"cam_det": None})["cam_det"]
    mono = s["arms"]["0.5"]["mono3d"]
    assert mono["NDS"]["mean"] == pytest.approx(0.2 + 0.03 + 0.0115)
    assert mono["vs_scratch"]["NDS"]["mean_diff"] == pytest.approx(0.03)
    assert mono["vs_unipad"]["mAP"]["mean_diff"] == pytest.approx(-0.01)
    assert mono["vs_scratch"]["NDS"]["ci95"] == pytest.approx([0.03, 0.03])
    assert "vs_scratch" in s["arms"]["0.5"]["unipad"] and s["arms"]["0.5"]["scratch"]["vs_scratch"] == {}
    rows = {(r["control"], r["treated"]): r["mean_diff"] for r in s["secondary"]}
    assert rows[("scratch", "mono3d")] == pytest.approx(0.03) and rows[("mono3d", "unipad")] == pytest.approx(0.02)
    text = (tmp_path / "results" / "report.md").read_text()
    assert "paper: Table 3 (UVTR-C" in text and "NDS − scratch | NDS − unipad | mAP − scratch" in text
    table = text.split("test scenes, per arm")[1].splitlines()  # after the validation and tested rows
    row = next(line for line in table if line.startswith("| 50 % | mono3d |"))
    assert row.startswith("| 50 % | mono3d | 0.2415 [") and "| +0.0300 [+0.0300, +0.0300] |" in row
    assert row.endswith("| + monocular 3D detector (FCOS3D): 31.7 / 29.0 |")
    assert next(line for line in table if line.startswith("| 50 % | scratch_cm |")).endswith("| – |")
    assert "paper row without an arm here: + 2D detector (Mask R-CNN, nuImages 2D labels): 29.4 / 27.7" in text


def test_the_init_arm_and_depth_jobs_compose_and_pass_the_config_checks(tmp_path):
    """The mono3d arm's fine-tune and the depth pre-training, as the runner hands them to train.py."""
    from tests.conftest import compose_with_init
    from unipad.app.config_checks import check_config

    cfg = tables_3_4(tmp_path)
    jobs = {j.name: j for j in gain_v2.plan(cfg, ["cam_det"], {"cam_det": {f: 400 for f in cfg["fractions"]}},
                                             tmp_path, ["threads=1"])}
    mono = compose_with_init(jobs["cam_det/mono3d_f50_r0"].overrides, run_dir=tmp_path / "mono")
    check_config(mono)
    assert mono.encoder.init == "stage" and mono.encoder.weights == str(tmp_path / "init2d/mono3d2d/pretrained.pt")
    assert mono.pretrained is None and mono.data.label_fraction == 0.5 and mono.fpn.out_channels == 64
    depth = compose_with_init(jobs["pretrain/pretrain_camera_depth_r0"].overrides, run_dir=tmp_path / "depth")
    check_config(depth)
    assert depth.encoder.weights == str(tmp_path / "init2d/spark2d/pretrained.pt") and depth.task.renderer is None


def test_parallel_jobs_wait_for_the_export_they_read_and_record_how_many_shared_the_machine(tmp_path, monkeypatch):
    import threading
    import time

    cfg = study(tmp_path, fractions=[0.05], budgets={0.05: 400})
    jobs = gain_v2.plan(cfg, ["seg"], {"seg": {0.05: 400}}, tmp_path / "work", [])
    lock, active, peak, done, started = threading.Lock(), [0], [0], set(), {}

    def fake(name, overrides, run_dir, log):
        with lock:
            started[name] = set(done)
            active[0] += 1
            peak[0] = max(peak[0], active[0])
        time.sleep(0.02)
        with lock:
            active[0] -= 1
            done.add(name)
        return {"val/miou_devkit": 0.5}, 2.0

    monkeypatch.setattr(gain_v2, "run_job", fake)
    gain_v2.run_jobs(cfg, jobs, lambda m: None, parallel=2)
    assert peak[0] == 2
    for j in jobs:
        reads = gain_v2.job_inputs(j)
        assert reads == ([j.after] if j.after else []) and set(reads) <= started[j.name], (j.name, reads)
        assert json.loads(gain_v2.result_path(cfg, j).read_text())["jobs_in_parallel"] == 2


def test_budget_chains_run_in_parallel_and_choose_what_one_at_a_time_chooses(tmp_path, monkeypatch):
    curves = {0.05: {100: 0.2, 200: 0.3, 400: 0.31}, 1.0: {100: 0.4, 200: 0.41, 400: 0.5}}
    chosen = []
    for parallel in (1, 2):
        cfg = study(tmp_path / str(parallel), budgets="select", fractions=[0.05, 1.0],
                    budget_search={"start": 100, "max": 800, "tolerance": 0.1})
        ran = []

        def fake(name, overrides, run_dir, log, ran=ran):
            ran.append(name)
            if name.startswith("pretrain/"):
                return {"val/loss": 1.0}, 1.0
            frac = float(value(overrides, "data.label_fraction"))
            return {"val/miou_devkit": curves[frac][int(value(overrides, "trainer.max_steps"))]}, 1.0

        monkeypatch.setattr(gain_v2, "run_job", fake)
        rec = gain_v2.select_budgets(cfg, ["seg"], tmp_path / str(parallel) / "work", [], lambda m: None, parallel)
        chosen.append({f: (r["selected"], r["converged"], r["curve"]) for f, r in rec["seg"].items()})
        assert sorted(n for n in ran if "budget" in n) == ["seg/budget_f100_b100", "seg/budget_f100_b200",
                                                           "seg/budget_f5_b100", "seg/budget_f5_b200",
                                                           "seg/budget_f5_b400"]
        # two at once: the pre-trainings (which need no budget) fill the slots after the chains
        pres = sorted(n for n in ran if "budget" not in n)  # two fillers may start at once: either order
        assert pres == ([] if parallel == 1 else [f"pretrain/pretrain_lidar_r{r}" for r in range(3)])
    assert chosen[0] == chosen[1] and chosen[0]["0.05"][:2] == (200, True) and chosen[0]["1"][:2] == (100, True)


def test_a_study_with_its_own_fractions_selects_budgets_and_fine_tunes_only_at_those(tmp_path, monkeypatch):
    cfg = study(tmp_path, budgets="select", fractions=[0.05, 1.0],
                budget_search={"start": 100, "max": 400, "tolerance": 0.1})
    cfg["studies"]["seg"].update(fractions=[1.0], primary={"metric": "miou", "fraction": 1.0})
    gain_v2.check_study(cfg, "test")
    ran = []

    def fake(name, overrides, run_dir, log):
        ran.append(name)
        return {"val/miou_devkit": 0.5}, 1.0

    monkeypatch.setattr(gain_v2, "run_job", fake)
    rec = gain_v2.select_budgets(cfg, ["seg"], tmp_path / "work", [], lambda m: None)
    assert list(rec["seg"]) == ["1"] and ran == ["seg/budget_f100_b100", "seg/budget_f100_b200"]
    steps, _ = gain_v2.budgets_of(cfg, ["seg"])
    assert steps == {"seg": {1.0: 100}}
    fines = [j for j in gain_v2.plan(cfg, ["seg"], steps, tmp_path / "work", []) if j.study == "seg"]
    assert {j.fraction for j in fines} == {1.0} and len(fines) == 3 * 3  # replicates x arms, 100 % only
    cfg["studies"]["seg"]["fractions"] = [0.05, 1.0]  # the record lacks 5 %: refused, not guessed
    with pytest.raises(SystemExit, match=r"no budget for fractions \[0.05\]"):
        gain_v2.budgets_of(cfg, ["seg"])


def test_a_lost_run_folder_reruns_the_exports_still_read_and_the_report_names_mixed_versions(tmp_path, monkeypatch):
    """The run folders are lost between two invocations: the pre-trainings whose fine-tunes are not all finished run
    again (not the one whose readers are all done); a re-run with other weights keeps the earlier digest, and a
    finished fine-tune that read the earlier version is named in the report."""
    from unipad.artifacts.export import weights_digest

    cfg = study(tmp_path, fractions=[0.05, 1.0], budgets={0.05: 400, 1.0: 800})
    work = tmp_path / "work"
    jobs = gain_v2.plan(cfg, ["seg"], {"seg": {0.05: 400, 1.0: 800}}, work, [])
    calls, runs = [], {}

    def fake(name, overrides, run_dir, log):
        if name == "seg/scratch_f100_r1" and not (tmp_path / "lost").exists():
            raise SystemExit("error: interrupted")
        calls.append(name)
        runs[name] = runs.get(name, 0) + 1
        # replicate 1's pre-training gives other weights when run again, replicate 2's the same (deterministic)
        fake_export(run_dir, name, runs[name] if name == "pretrain/pretrain_lidar_r1" else 0)
        return {"val/miou_devkit": 0.5}, 1.0

    monkeypatch.setattr(gain_v2, "run_job", fake)
    monkeypatch.setattr(gain_v2, "plot_label_efficiency", lambda summary, path: None)
    with pytest.raises(SystemExit, match="interrupted"):
        gain_v2.run_jobs(cfg, jobs, lambda m: None)
    first = gain_v2.read_result(cfg, jobs[1])  # pretrain/pretrain_lidar_r1
    unipad_f5_r1 = gain_v2.read_result(cfg, next(j for j in jobs if j.name == "seg/unipad_f5_r1"))
    assert unipad_f5_r1["input_digests"] == {"pretrain/pretrain_lidar_r1": first["export_digest"]}
    import shutil

    shutil.rmtree(work)  # every run folder lost
    (tmp_path / "lost").mkdir()
    calls.clear()
    logged = []
    gain_v2.run_jobs(cfg, jobs, logged.append)
    rest = [j.name for j in jobs[3:] if j.replicate == 2 or j.name.endswith(("f100_r1",))]
    assert calls == ["pretrain/pretrain_lidar_r1", "pretrain/pretrain_lidar_r2", *rest]
    assert any("pretrain/pretrain_lidar_r1 finished earlier but its export" in m for m in logged)
    again = gain_v2.read_result(cfg, jobs[1])
    assert again["export_digest"] == weights_digest(work / "pretrain" / "pretrain_lidar_r1" / "pretrained.pt")
    assert again["earlier_export_digests"] == [first["export_digest"]] != [again["export_digest"]]
    assert "earlier_export_digests" not in gain_v2.read_result(cfg, jobs[2])  # r2 came out the same
    summary = gain_v2.report(cfg, ["seg"], jobs, {"seg": None})
    assert summary["seg"]["version_mismatches"] == [
        (f"seg/unipad_f5_r1 read pretrain/pretrain_lidar_r1 at weights {first['export_digest'][:12]}, which has "
         f"since run again ({again['export_digest'][:12]})")]
    assert "warning: seg/unipad_f5_r1 read" in (tmp_path / "results" / "report.md").read_text()


def test_on_finish_scores_each_fine_tune_as_it_finishes_and_the_report_keeps_them_sealed(tmp_path, monkeypatch):
    """test_scoring: on_finish: each fine-tune is scored on the test world right after it trains; one whose scoring
    was interrupted is scored next time without training again; no test number is reported before every fine-tune
    of the study is finished, even where an arm's replicates are all scored."""
    from unipad.artifacts.checkpoint import write_json
    from unipad.artifacts.export import weights_digest

    cfg = study(tmp_path, fractions=[0.05, 1.0], budgets={0.05: 400, 1.0: 800}, test_scoring="on_finish",
                bootstrap={"n": 200, "seed": 0})
    jobs = gain_v2.plan(cfg, ["seg"], {"seg": {0.05: 400, 1.0: 800}}, tmp_path / "work", [])
    trained, scored, fail = [], [], {"train": "seg/scratch_cm_f100_r2", "score": "seg/unipad_f5_r0"}

    def fake(name, overrides, run_dir, log):
        if name == fail.get("train") and fail.pop("train"):
            raise SystemExit("error: interrupted")
        trained.append(name)
        fake_export(run_dir, name)
        return {"val/miou_devkit": 0.5}, 1.0

    def fake_score(cfg, job, kind, threads, log):
        if job.name == fail.get("score") and fail.pop("score"):
            raise SystemExit("error: scoring interrupted")
        scored.append((job.name, threads))
        miou = 0.3 + (0.05 if job.arm == "unipad" else 0.0)
        write_json(gain_v2.result_path(cfg, job, test=True),
                   {"job": job.name, "config_hash": gain_v2.result_hash(cfg, job, test=True), "pooled": {},
                    "export_digest": weights_digest(gain_v2.export_file(job)),
                    "per_scene": {f"scene-{i}": {"miou": miou + 0.01 * i} for i in range(4)}})

    monkeypatch.setattr(gain_v2, "run_job", fake)
    monkeypatch.setattr(gain_v2, "score_test_job", fake_score)
    monkeypatch.setattr(gain_v2, "plot_label_efficiency", lambda summary, path: None)
    fines = [j.name for j in jobs if j.study]
    with pytest.raises(SystemExit, match="scoring interrupted"):
        gain_v2.run_jobs(cfg, jobs, lambda m: None, score=True, threads=1)
    assert [n for n, _ in scored] == ["seg/scratch_f5_r0"]
    listing = gain_v2.plan_listing(cfg, ["seg"], tmp_path / "work")
    assert "seg/scratch_f5_r0\t400 steps\tfinished, test scored" in listing
    assert "seg/unipad_f5_r0\t400 steps\tfinished, test not scored yet" in listing
    with pytest.raises(SystemExit, match="error: interrupted"):
        gain_v2.run_jobs(cfg, jobs, lambda m: None, score=True, threads=1)
    assert trained.count("seg/unipad_f5_r0") == 1  # trained before its scoring was cut: now scored, not trained
    assert [n for n, _ in scored] == fines[:-1] and {t for _, t in scored} == {1}
    p = gain_v2.report(cfg, ["seg"], jobs, {"seg": None})["seg"]
    # 5 % is scored for every arm and replicate, but one fine-tune of the study is unfinished: sealed
    assert p["primary"]["mean_diff"] is None and p["secondary"] == [] and p["label_efficiency"] == {"scratch": {},
                                                                                                "unipad": {}, "scratch_cm": {}}
    assert p["primary"]["status"] == f"test scenes sealed until the study is finished ({len(fines) - 1} of {len(fines)} fine-tunes)"
    gain_v2.run_jobs(cfg, jobs, lambda m: None, score=True, threads=1)
    p = gain_v2.report(cfg, ["seg"], jobs, {"seg": None})["seg"]["primary"]
    assert p["status"] == "scored" and p["mean_diff"] == pytest.approx(0.05) and p["n_replicates"] == 3


def test_score_test_refuses_in_one_line_when_the_fine_tunes_exports_are_gone(tmp_path, monkeypatch):
    cfg = study(tmp_path, fractions=[0.05], budgets={0.05: 400})
    cfg["path"] = "benchmarks/studies/gain_v2_default.yaml"
    jobs = gain_v2.plan(cfg, ["seg"], {"seg": {0.05: 400}}, tmp_path / "work", [])
    monkeypatch.setattr(gain_v2, "run_job", lambda n, o, d, log: ({"val/miou_devkit": 0.5}, 1.0))  # no export left
    gain_v2.run_jobs(cfg, jobs, lambda m: None)
    with pytest.raises(SystemExit, match=r"^error: --score-test: the exports of 9 finished fine-tunes are gone \(e\.g\. "
                                         r".*seg/scratch_f5_r0/finetuned\.pt: a lost run folder\); set test_scoring: "
                                         r"on_finish in benchmarks/studies/gain_v2_default\.yaml and run the study again"):
        gain_v2.score_test(cfg, jobs, None, lambda m: None)
