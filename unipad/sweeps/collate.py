"""Collate a Hydra multirun folder into a markdown table (and optionally a plot).

    python sweeps/collate.py outputs/multirun/mask_ratio_<time> --metric val/depth_l1 [--out table.md] [--plot plot.png]
    python sweeps/collate.py outputs/multirun/renderer_<time> --stage finetune --metric val/NDS

Each job folder must hold ``.hydra/overrides.yaml`` (written by Hydra) and ``metrics.json``
(written by unipad.callbacks.metrics_file.MetricsFile); with ``--stage finetune`` the metrics of the
job's fine-tune stage (``<job>/finetune/metrics.json``, see unipad/app/stages.py) are read. Rows are grouped by the overrides that
differ between jobs, excluding ``seed``; with several seeds per group the table shows
mean ± std and the seed count. Jobs without the metric are listed in the table's ``failed`` column, never
dropped, and below the table every job whose ``job_status.json`` (unipad/sweeps/sweep_job.py) says it failed is
listed with its swept values and its one error line. When no job has the metric, stderr names the metric
keys the jobs do have (closest match first). The exit status is 1 then, or when any job failed (one
``error: K of N jobs failed: ...`` line on stderr). At the end of a multirun the same table and plot are
written into the sweep folder and printed by unipad.sweeps.multirun_summary.
"""
from __future__ import annotations

import argparse
import difflib
import statistics
import sys
from pathlib import Path

import yaml

from unipad.artifacts.run_folder import read_metrics
from unipad.sweeps.sweep_job import FAILED, read_job_status


def read_jobs(sweep_dir: Path, metric: str, which: str = "last", stage: str = "pretrain") -> list[dict]:
    """One dict per job folder: {"dir", "overrides": {key: value}, "value": float | None,
    "keys": the metric keys of that validation pass (None without a metrics file),
    "status": its job_status.json (unipad/sweeps/sweep_job.py) or None}."""
    jobs = []
    for hydra_dir in sorted(sweep_dir.glob("*/.hydra"), key=lambda p: (len(p.parent.name), p.parent.name)):
        job_dir = hydra_dir.parent
        overrides = {}
        for item in yaml.safe_load((hydra_dir / "overrides.yaml").read_text()) or []:
            key, _, value = item.partition("=")
            overrides[key.lstrip("+~")] = value
        value, keys = None, None
        metrics_file = (job_dir if stage == "pretrain" else job_dir / stage) / "metrics.json"
        data = read_metrics(metrics_file)  # None: the job never validated; a corrupt file is one line naming it
        if data is not None:
            row = data.get(which, {})
            value, keys = row.get(metric), [k for k in row if k not in ("epoch", "step")]
        jobs.append({"dir": job_dir, "overrides": overrides, "value": value, "keys": keys,
                     "status": read_job_status(job_dir)})
    if not jobs:
        raise SystemExit(f"error: {sweep_dir}: no job folders with .hydra/overrides.yaml found")
    return jobs


def closest_keys(metric: str, keys: list[str] | set[str]) -> list[str]:
    """``keys`` ordered by closeness to ``metric``, case-insensitively: equal, then one containing the other, then
    by difflib's similarity ratio (best first); ties by name."""
    m = metric.lower()

    def rank(key: str) -> tuple[int, float, str]:
        k = key.lower()
        return (0 if k == m else 1 if m in k or k in m else 2, -difflib.SequenceMatcher(None, m, k).ratio(), key)

    return sorted(set(keys), key=rank)


def missing_metric_hint(jobs: list[dict], metric: str, stage: str = "pretrain", which: str = "last",
                        shown: int = 12) -> str | None:
    """One line for stderr when no job has ``metric``: the keys the jobs do have, closest first; else None."""
    if any(j["value"] is not None for j in jobs):
        return None
    where = "metrics.json" if stage == "pretrain" else f"{stage}/metrics.json"
    keys = {k for j in jobs for k in (j["keys"] or ())}
    if not keys:
        return f"error: no job has a {where} with metrics: every job failed or is still running"
    ordered = closest_keys(metric, keys)
    more = f", ... ({len(ordered) - shown} more)" if len(ordered) > shown else ""
    return (f"error: --metric {metric}: in none of the {len(jobs)} jobs' {where} ({which} validation); "
            f"their metric keys, closest first: {', '.join(ordered[:shown])}{more}")


def swept_keys(jobs: list[dict]) -> list[str]:
    keys = sorted({k for j in jobs for k in j["overrides"]})
    return [k for k in keys if k != "seed" and len({j["overrides"].get(k) for j in jobs}) > 1] or [
        k for k in keys if k != "seed"
    ]


def table(jobs: list[dict], metric: str) -> tuple[str, list[tuple[str, float, float, int]]]:
    """Markdown table text and rows (label, mean, std, n) in sweep order."""
    keys = swept_keys(jobs)
    groups: dict[tuple, list] = {}
    for j in jobs:
        groups.setdefault(tuple(j["overrides"].get(k, "") for k in keys), []).append(j)
    lines = ["| " + " | ".join(keys + [metric, "seeds", "failed"]) + " |", "|" + "---|" * (len(keys) + 3)]
    rows = []
    for combo, members in groups.items():
        vals = [m["value"] for m in members if m["value"] is not None]
        failed = [m["dir"].name for m in members if m["value"] is None]
        if vals:
            mean = statistics.fmean(vals)
            std = statistics.stdev(vals) if len(vals) > 1 else 0.0
            cell = f"{mean:.4f} ± {std:.4f}" if len(vals) > 1 else f"{mean:.4f}"
            rows.append((", ".join(combo), mean, std, len(vals)))
        else:
            cell = "n/a"
        lines.append("| " + " | ".join(list(combo) + [cell, str(len(vals)), ", ".join(failed) or "-"]) + " |")
    return "\n".join(lines) + "\n", rows


def failed_jobs(jobs: list[dict]) -> list[dict]:
    """The jobs whose job_status.json says they failed or were interrupted."""
    return [j for j in jobs if (j["status"] or {}).get("status") in FAILED]


def failure_lines(jobs: list[dict]) -> str:
    """Markdown under the table: each failed job, its swept values and its one error line ('' when none failed)."""
    failed, keys = failed_jobs(jobs), swept_keys(jobs)
    if not failed:
        return ""
    lines = [f"{len(failed)} of {len(jobs)} jobs failed:"]
    for j in failed:
        values = ", ".join(f"{k}={j['overrides'].get(k, '')}" for k in keys)
        lines.append(f"- job {j['dir'].name} ({values}): {j['status'].get('error') or j['status']['status']}")
    return "\n" + "\n".join(lines) + "\n"


def failed_line(jobs: list[dict]) -> str | None:
    """One line for stderr when jobs failed (``error: 1 of 3 jobs failed: 2``); else None."""
    failed = failed_jobs(jobs)
    if not failed:
        return None
    return f"error: {len(failed)} of {len(jobs)} jobs failed: {', '.join(j['dir'].name for j in failed)}"


def report(jobs: list[dict], metric: str) -> tuple[str, list[tuple[str, float, float, int]]]:
    """The table, then the failed jobs with their error lines; and the table's rows (see :func:`table`)."""
    text, rows = table(jobs, metric)
    return text + failure_lines(jobs), rows


def plot(rows: list[tuple[str, float, float, int]], metric: str, path: Path, xlabel: str = "") -> None:
    """Bar plot of the rows' mean ± std: x = the swept values (``xlabel``: the swept keys), y = ``metric``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(4, 1.2 * len(rows)), 3.2))
    ax.bar(range(len(rows)), [r[1] for r in rows], yerr=[r[2] for r in rows], capsize=4, color="#4C72B0")
    ax.set_xticks(range(len(rows)), [r[0] for r in rows], rotation=20)
    ax.set_ylabel(metric)
    ax.set_xlabel(xlabel)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(jobs: list[dict], metric: str, text: str, rows: list, out: Path | None, plot_path: Path | None
                  ) -> None:
    """``text`` to ``out`` and the rows' plot to ``plot_path`` (each when given; the plot only with rows), atomically."""
    if not out and not (plot_path and rows):
        return
    from unipad.artifacts.checkpoint import atomic_path  # (imports torch: only when something is written)

    if out:
        with atomic_path(out) as tmp:
            tmp.write_text(text)
    if plot_path and rows:
        with atomic_path(plot_path) as tmp:  # the temp name keeps the suffix: matplotlib picks the format from it
            plot(rows, metric, tmp, xlabel=", ".join(swept_keys(jobs)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep_dir", type=Path)
    p.add_argument("--metric", default="val/depth_l1")
    p.add_argument("--which", default="last", choices=["first", "last"], help="validation pass to report")
    p.add_argument("--stage", default="pretrain", choices=["pretrain", "finetune"], help="which stage's metrics")
    p.add_argument("--out", type=Path, help="write the markdown table here too")
    p.add_argument("--plot", type=Path, help="write a bar plot (PNG) of the metric per value")
    args = p.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"error: {args.sweep_dir}: not a folder", file=sys.stderr)
        return 2
    try:
        jobs = read_jobs(args.sweep_dir, args.metric, args.which, args.stage)
    except ValueError as e:  # a corrupt metrics.json, named
        print(f"error: {e}", file=sys.stderr)
        return 2
    text, rows = report(jobs, args.metric)
    print(text, end="")
    write_outputs(jobs, args.metric, text, rows, args.out, args.plot)
    problems = [line for line in (missing_metric_hint(jobs, args.metric, args.stage, args.which), failed_line(jobs))
                if line]
    for line in problems:
        print(line, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
