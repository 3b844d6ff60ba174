"""docs/results.md from the committed result JSON files, so that the page's numbers cannot drift from the runs.

    python benchmarks/results_page.py [--check]

Reads (each written by the benchmark named beside it; a missing file leaves its section saying so):
  docs/results/paper_reference.json   the paper's own numbers (quoted, with their table), not ours
  docs/results/quickstart.json        benchmarks/quickstart.py: the README quickstart run as written
  docs/results/camera.json            benchmarks/camera.py: the camera pipeline (per-job files in docs/results/camera/)
  docs/results/lift_coverage.json     benchmarks/lift_coverage.py
  docs/results/step.json              benchmarks/step.py --out docs/results/step.json: step time per job kind
  docs/results/gain_v2*/summary.json  benchmarks/gain_v2.py --report: the gain study v2, per study config (default,
                                      lidar, tables_3_4), when it exists
``--check`` exits 1 when docs/results.md differs from what the files give (the test suite runs it).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from unipad.artifacts.checkpoint import atomic_path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "results.md"
SOURCES = {
    "paper": ROOT / "docs" / "results" / "paper_reference.json",
    "quickstart": ROOT / "docs" / "results" / "quickstart.json",
    "camera": ROOT / "docs" / "results" / "camera.json",
    "coverage": ROOT / "docs" / "results" / "lift_coverage.json",
    "step": ROOT / "docs" / "results" / "step.json",
    "gain_v2": ROOT / "docs" / "results" / "gain_v2" / "summary.json",
    "gain_v2_lidar": ROOT / "docs" / "results" / "gain_v2_lidar" / "summary.json",
    "gain_v2_tables_3_4": ROOT / "docs" / "results" / "gain_v2_tables_3_4" / "summary.json",
}
GAIN_CONFIGS = {"gain_v2": "default", "gain_v2_lidar": "lidar", "gain_v2_tables_3_4": "tables_3_4"}


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _f(v, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _missing(key: str) -> list[str]:
    return [f"*No results yet: `{SOURCES[key].relative_to(ROOT)}` does not exist.*", ""]


def paper_section(paper: dict | None) -> list[str]:
    out = ["## What the paper reports (nuScenes val; quoted, not re-measured here)", ""]
    if paper is None:
        return out + _missing("paper")
    out += ["| experiment | scratch | UniPAD | source |", "|---|---|---|---|"]
    out += [f"| {r['what']} | {r['scratch']} | {r['unipad']} | {r['source']} |" for r in paper["rows"]]
    return out + ["", paper.get("note", ""), ""]


def quickstart_section(q: dict | None) -> list[str]:
    out = ["## What the quickstart gives (synthetic world, preset=cpu, this project's 2-core CI-class machine)", ""]
    if q is None:
        return out + _missing("quickstart")
    out += ["| step | command | wall | result |", "|---|---|---|---|"]
    for r in q["steps"]:
        if "end" in r:
            keys = [k for k in ("val/depth_abs_rel", "val/NDS", "val/mAP") if k in r["end"]]
            res = ", ".join(f"{k} {_f(r['start'].get(k))} → {_f(r['end'][k])}" for k in keys)
        elif "metrics" in r:
            res = ", ".join(f"{k} {_f(v)}" for k, v in sorted(r["metrics"].items()) if k in ("val/NDS", "val/mAP"))
        else:
            res = f"{len(r['files'])} files ({', '.join(sorted({Path(f).suffix for f in r['files']}))})"
        wall = "–" if r["wall_s"] is None else f"{r['wall_s'] / 60:.1f} min"
        out.append(f"| {r['step']} | `{r['command']}` | {wall} | {res} |")
    extra = f" with `{' '.join(q['extra'])}`" if q.get("extra") else ""
    return out + ["", (f"Measured {q['date']}{extra} by `python benchmarks/quickstart.py`; RUNS = its work folder. "
                  "Wall times drift by up to 2× between days on this machine."), ""]


def camera_section(cam: dict | None, cov: dict | None) -> list[str]:
    out = ["## Camera pipeline (synthetic world, CPU preset; test = world seed 4242, never used in development)", ""]
    if cam is None:
        return out + _missing("camera")
    p, s, u = cam.get("pretrain", {}), cam.get("scratch_100", {}), cam.get("unipad_100", {})
    out += ["| | value | target (issue) | replicates |", "|---|---|---|---|",
            (f"| pre-training depth abs-rel (all / masked pixels) | {_f(p.get('abs_rel'))} / "
            f"{_f(p.get('abs_rel_masked'))} | ≤ 0.20 | {p.get('n_seeds', 0)} |"),
            f"| pre-training RGB PSNR | {_f(p.get('psnr'), 1)} dB | ≥ 22 dB | {p.get('n_seeds', 0)} |",
            (f"| scratch detector, 100 % labels: NDS / mAP / car AP | {_f(s.get('nds'))} / {_f(s.get('map'))} / "
            f"{_f(s.get('car_ap'))} | 0.20 / 0.10 / 0.25 | {s.get('n_seeds', 0)} |"),
            (f"| UniPAD detector, 100 % labels: NDS / mAP / car AP | {_f(u.get('nds'))} / {_f(u.get('map'))} / "
            f"{_f(u.get('car_ap'))} | | {u.get('n_seeds', 0)} |")]
    for key, row in sorted(cam.items()):
        if key.startswith("gain_"):
            frac, _, grid = key[5:].partition("_")
            where = f"at {frac} % labels" + (", objects within the grid" if grid else "")
            diffs = ", ".join(_f(d) for d in row.get("nds_diffs", []))
            # the paper's camera gain is at full labels (UVTR-C 25.2 -> 32.9 NDS); it has no label-fraction rows
            paper = ("the paper: +31 % relative (full labels)" if frac == "100" else
                     "the paper: none at this fraction (+31 % relative at full labels)")
            out.append(f"| UniPAD − scratch NDS {where} (per pre-training seed) | mean "
                       f"{_f(row.get('mean_nds_diff'))} ({diffs}) | {paper} | {len(row.get('nds_diffs', []))} |")
            for metric in ("NDS", "mAP"):
                b = row.get(f"bootstrap_{metric}")
                if b:  # per test scene, seeds and scenes resampled (benchmarks/stats.py)
                    lo, hi = b["ci95"]
                    out.append(f"| UniPAD − scratch {metric} {where}, per test scene: mean, 95 % "
                               f"interval (seeds {', '.join(map(str, row['bootstrap_seeds']))} × "
                               f"{row['bootstrap_scenes']} scenes) | {_f(b['mean_diff'])} [{_f(lo)}, {_f(hi)}], "
                               f"p {_f(b['p'])} | | {b['n_replicates']} |")
    for arm, name in (("scratch", "scratch"), ("unipad", "UniPAD")):
        g = cam.get(f"{arm}_100_grid_range")
        if g:
            out.append(f"| {name} detector, 100 % labels, objects within the grid: NDS / mAP / car AP | "
                       f"{_f(g.get('nds'))} / {_f(g.get('map'))} / {_f(g.get('car_ap'))} | | {g.get('n_seeds', 0)} |")
    if cov is not None:
        out.append(f"| lift coverage of in-view voxels, lowest band 0-32 m | {cov['cpu_min_0_32']:.1%} | ≥ 90 % | – |")
    return out + ["", ("By `python benchmarks/camera.py` (per job: `docs/results/camera/<job>.json`) and "
                  "`python benchmarks/lift_coverage.py`. One pre-training seed is no evidence for or against a "
                  "gain: the replicate count is in the last column. \"Objects within the grid\": the same "
                  "predictions scored with the devkit's class ranges clipped to the grid's inscribed radius (32 m; "
                  "`task.evaluator.class_range=grid`), since a third of the scored cars lie beyond the CPU grid "
                  "(`python benchmarks/gt_range.py`)."), ""]


def step_section(step: dict | None) -> list[str]:
    out = [(f"## Step time per job kind (`python benchmarks/step.py --out docs/results/step.json`, preset="
           f"{(step or {}).get('preset', 'cpu')})"), ""]
    if step is None:
        return out + _missing("step")
    out += ["| job | s / step | forward | backward | parameters |", "|---|---|---|---|---|"]
    for name, r in step["rows"].items():
        b = r.get("breakdown", {})
        out.append(f"| {name} | {_f(r.get('step_s'), 2)} | {_f(b.get('forward_s'), 2)} | {_f(b.get('backward_s'), 2)} "
                   f"| {_f(r.get('params_m'), 2)} M |")
    return out + ["", (f"{step.get('threads', '?')} threads; batch of 2 frames. Compare rows within one file only "
                  "(the machine drifts between days)."), ""]


def gain_section(gains: dict[str, dict | None]) -> list[str]:
    """``gains``: per study config (``--study`` name) its summary.json, or None where it has not reported."""
    out = ["## Pre-training gain, study v2 (label efficiency; pre-training seeds as replicates)", ""]
    if all(g is None for g in gains.values()):
        return out + [("*Not run yet* (no `docs/results/gain_v2*/summary.json`). The earlier study's "
                      "numbers (one pre-training shared by all fine-tune seeds, fixed 100-step fine-tunes) are in "
                      "docs/benchmarks.md, \"Pre-training gain\", and do not separate label efficiency from a warm "
                      "start."), ""]
    out += [("`python benchmarks/gain_v2.py --study <config> --report`; the test scenes stay sealed (no number) until "
            "every fine-tune of a study has finished."), "",
            "| config | study | primary endpoint | mean difference | 95 % interval | replicates | status |",
            "|---|---|---|---|---|---|---|"]
    for config, gain in gains.items():
        for name, r in sorted((gain or {}).items()):
            pr = r.get("primary", {})
            ci = pr.get("ci95") or [None, None]
            out.append(f"| {config} | {name} | {pr.get('endpoint', '')} | {_f(pr.get('mean_diff'))} | "
                       f"[{_f(ci[0])}, {_f(ci[1])}] | {pr.get('n_replicates', 0)} | {pr.get('status', '')} |")
    return out + [""]


def render_page() -> str:
    data = {k: _load(p) for k, p in SOURCES.items()}
    lines = ["# Results", "",
             "Generated by `python benchmarks/results_page.py` from the committed result files; do not edit by hand.",
             ("Every number below comes from one of those files and names the command that wrote it. The synthetic "
             "world is not nuScenes: its numbers measure this code, not the paper's claims on real data."), ""]
    lines += paper_section(data["paper"])
    lines += quickstart_section(data["quickstart"])
    lines += camera_section(data["camera"], data["coverage"])
    lines += gain_section({config: data[key] for key, config in GAIN_CONFIGS.items()})
    lines += step_section(data["step"])
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/results.md is out of date")
    args = ap.parse_args(argv)
    page = render_page()
    if args.check:
        if not PAGE.is_file() or PAGE.read_text() != page:
            print(f"error: {PAGE.relative_to(ROOT)} is out of date; run python benchmarks/results_page.py",
                  file=sys.stderr)
            return 1
        return 0
    with atomic_path(PAGE) as tmp:
        tmp.write_text(page)
    print(f"wrote {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
