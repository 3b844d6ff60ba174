"""The gain study v2's test worlds are untouched: no other config or benchmark default points at them, and the
study config's rules (separate worlds, >= 20 test scenes, >= 3 replicates with distinct seeds) are enforced."""
import copy
import re
import sys
from pathlib import Path

import pytest
import yaml

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import gain_v2

STUDIES = sorted(gain_v2.STUDY_DIR.glob("gain_v2_*.yaml"))
CONFIG_FILES = sorted([*(ROOT / "conf").rglob("*.yaml"), *(ROOT / "sweeps").rglob("*.yaml"), *STUDIES])
# the command-line defaults: benchmarks, sweeps, the Makefile's targets
BENCHMARK_FILES = sorted([*(ROOT / "benchmarks").glob("*.py"), *(ROOT / "sweeps").rglob("*.py"), ROOT / "Makefile"])


def seed_values(node) -> list:
    """Every value of a key named ``seed`` or ending in ``_seed`` anywhere in a parsed YAML document."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            if isinstance(k, str) and (k == "seed" or k.endswith("_seed")) and not isinstance(v, (dict, list)):
                out.append(v)
            out += seed_values(v)
    elif isinstance(node, list):
        for v in node:
            out += seed_values(v)
    return out


def test_there_are_study_configs_and_they_pass_the_checks():
    assert {p.name for p in STUDIES} >= {"gain_v2_default.yaml", "gain_v2_quick.yaml"}
    for path in STUDIES:
        gain_v2.load_study(str(path))


def test_no_other_config_or_benchmark_default_points_at_a_test_world():
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    texts = {p: p.read_text() for p in [*CONFIG_FILES, *BENCHMARK_FILES]}
    seeds = {p: [v for doc in yaml.load_all(texts[p], Loader=loader) for v in seed_values(doc)] for p in CONFIG_FILES}
    resolved = {s: gain_v2.load_study(str(s)) for s in STUDIES}  # `extends` resolved
    dev_seeds = {c["world"]["dev"]["seed"] for c in resolved.values()}
    for study in STUDIES:
        test_seed = resolved[study]["world"]["test"]["seed"]
        token = re.compile(rf"(?<![\w.]){test_seed}(?![\w.])")
        # a world seed of its own: the test scenes (that export's val scenes) are in no development world
        assert test_seed not in dev_seeds
        # the file that declares the worlds: the study's own, or (extends) the last one of its chain that does
        chain = [*map(Path, resolved[study].get("extends", [])), study]
        owner = [p for p in chain if "world" in yaml.safe_load(p.read_text())][-1]
        for path, text in texts.items():
            if path == owner:
                assert len(token.findall(text)) == 1, f"{path}: the test seed must appear once, in world.test"
                continue
            assert not token.search(text), f"{path} mentions the test world seed {test_seed} of {study.name}"
            assert test_seed not in seeds.get(path, []), f"{path}: a seed key is {test_seed}, {study.name}'s test world"


def test_the_default_study_declares_the_protocol():
    cfg = gain_v2.load_study("default")
    assert cfg["world"]["test"]["val_scenes"] >= 20 and len(cfg["replicates"]) >= 3
    assert all(st["primary"]["fraction"] == 0.05 for st in cfg["studies"].values())
    assert {st["primary"]["metric"] for st in cfg["studies"].values()} == {"NDS", "miou"}
    assert {"seg", "lidar_det", "cam_det", "fusion_det", "fusion_merged"} == {st["kind"] for st in cfg["studies"].values()}
    lidar = [st for st in cfg["studies"].values() if st.get("pretrain") != "pretrain_camera"]
    assert all(st["augment_lidar"] == "official_finetune" for st in lidar)  # both arms: one job builder
    assert (ROOT / "conf" / "augment_lidar" / "official_finetune.yaml").is_file()


def test_the_tables_3_4_study_is_the_default_protocol_with_the_papers_arms():
    """Tables 3-4 run on the default study's worlds (the same test scenes), replicates, budgets rule, arms and
    statistics; its studies are the default's lidar_det_uvtr and cam_det plus the competing arms, each at the
    paper's ablation fraction (LiDAR 20 %, camera 50 %) with its primary endpoint there."""
    base, t34 = gain_v2.load_study("default"), gain_v2.load_study("tables_3_4")
    assert t34["extends"] == [str(gain_v2.study_path("default"))]
    assert t34["fractions"] == [0.2, 0.5]
    for key in ("preset", "world", "replicates", "pretrain_steps", "budgets", "budget_search", "arms",
                "camera_init", "kind_overrides", "bootstrap", "alpha"):
        assert t34[key] == base[key], key
    assert {t34[k] for k in ("name", "results_dir", "work_dir")}.isdisjoint({base[k] for k in ("results_dir", "work_dir")})
    added = ("pretext_arms", "init_arms", "paper", "fractions", "primary")
    for name, st in t34["studies"].items():
        assert {k: v for k, v in st.items() if k not in added} == {
            k: v for k, v in base["studies"][name].items() if k != "primary"}, name
    for name, f in (("lidar_det_uvtr", 0.2), ("cam_det", 0.5)):
        assert gain_v2.study_fractions(t34, name) == [f]
        assert t34["studies"][name]["primary"] == {**base["studies"][name]["primary"], "fraction": f}
    assert t34["studies"]["lidar_det_uvtr"]["pretext_arms"] == ["occupancy", "mae", "contrast"]
    assert t34["studies"]["cam_det"]["pretext_arms"] == ["depth"]
    assert t34["studies"]["cam_det"]["init_arms"] == {"mono3d": "mono3d2d"}


@pytest.mark.parametrize("change, message", [
    (lambda c: c["world"]["test"].update(seed=c["world"]["dev"]["seed"]), "world.test.seed"),
    (lambda c: c["world"]["test"].update(val_scenes=19), "at least 20 test scenes"),
    (lambda c: c.update(replicates=c["replicates"][:2]), "replicates"),
    (lambda c: c["replicates"][1].update(subset_seed=c["replicates"][0]["subset_seed"]), "subset_seed"),
    (lambda c: c["studies"]["seg"]["primary"].update(fraction=0.3), "primary.fraction"),
    (lambda c: c["studies"]["seg"]["primary"].update(metric="NDS"), "primary.metric"),
    (lambda c: c.update(budgets={0.05: 100}), "budgets"),
    (lambda c: c["studies"]["seg"].update(fractions=[0.3]), ("studies.seg.fractions: [0.3]: expected distinct label "
     "fractions among fractions")),
    (lambda c: c["studies"]["seg"].update(fractions=[0.1]), ("studies.seg.primary.fraction: 0.05: expected one of its "
     "fractions [0.1]")),
    (lambda c: c["studies"]["lidar_det_uvtr"].update(fractions=[0.05]), ("studies.fusion_merged.fractions: [0.1, 0.2, "
     "1.0]: not fractions of lidar_det_uvtr")),
    (lambda c: c["camera_init"].update(scratch="imagenet"), "camera_init"),
    (lambda c: c["camera_init"].update(overrides="threads=1"), "camera_init.overrides"),
])
def test_study_rules_are_enforced(change, message):
    cfg = copy.deepcopy(yaml.safe_load(gain_v2.study_path("default").read_text()))
    change(cfg)
    with pytest.raises(ValueError, match=re.escape(message)):
        gain_v2.check_study(cfg, "study.yaml")
