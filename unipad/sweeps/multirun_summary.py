"""At the end of a multirun: the jobs' comparison table and plot in the sweep folder, printed too; exit 1 if a job failed.

A Hydra callback (``hydra.callbacks``, conf/hydra/callbacks/multirun_summary.yaml), not a Lightning one: Hydra
calls :meth:`MultirunSummary.on_multirun_end` in the launching process once every job has ended (for the basic,
joblib and submitit launchers alike). It collates the sweep folder with sweeps/collate.py's functions (what
``python sweeps/collate.py <sweep folder> --stage S --metric M --out summary.md --plot summary.png`` does by hand)
and writes::

    <hydra.sweep.dir>/summary.md    the table (one row per swept value, mean ± std over seeds), then each failed
                                    job with its swept values and its one error line (job_status.json)
    <hydra.sweep.dir>/summary.png   bar plot of the metric per swept value (x: swept keys, y: metric)

The metric and stage default to what the jobs report in their job_status.json (the last stage's
``optimized_metric``: ``val/NDS`` of a detection fine-tune, ``val/loss_depth`` of a pre-training); ``metric`` /
``stage`` set them. When any job failed, one ``error:`` line on stderr and SystemExit(1) make the multirun's exit
status non-zero (a job's own failure only ends that job: unipad/sweeps/sweep_job.py).
The collation is :mod:`unipad.sweeps.collate` (``sweeps/collate.py`` is its command line).
"""
from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig


class MultirunSummary(Callback):
    def __init__(self, metric: str | None = None, stage: str | None = None, which: str = "last",
                 table: str = "summary.md", plot: str = "summary.png") -> None:
        if stage not in (None, "pretrain", "finetune"):
            raise ValueError(f"hydra.callbacks.multirun_summary.stage={stage!r}: expected null, pretrain or finetune")
        if which not in ("first", "last"):
            raise ValueError(f"hydra.callbacks.multirun_summary.which={which!r}: expected first or last")
        self.metric, self.stage, self.which, self.table, self.plot = metric, stage, which, table, plot

    def metric_and_stage(self, jobs: list[dict], config: DictConfig) -> tuple[str, str]:
        """The configured metric / stage, else the pair most of the finished jobs report, else the sweep config's
        ``optimized_metric`` and its stage (``finetune`` when it has a ``finetune`` list)."""
        reported = Counter((s["metric"], s["stage"]) for j in jobs if (s := j["status"]) and s.get("metric"))
        metric, stage = reported.most_common(1)[0][0] if reported else (
            config.get("optimized_metric") or "val/loss", "finetune" if config.get("finetune") else "pretrain")
        return self.metric or metric, self.stage or stage

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from unipad.sweeps import collate

        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            jobs = collate.read_jobs(sweep_dir, "", self.which)
        except SystemExit as e:  # no job folder at all: nothing ran
            print(e.code, file=sys.stderr)
            raise SystemExit(1) from None
        metric, stage = self.metric_and_stage(jobs, config)
        jobs = collate.read_jobs(sweep_dir, metric, self.which, stage)
        every_job_failed = len(collate.failed_jobs(jobs)) == len(jobs)
        try:  # a summary that cannot be written must not hide the failed jobs' exit status
            text, rows = collate.report(jobs, metric)
            print(f"\nmultirun summary: {len(jobs)} jobs in {sweep_dir} ({stage} stage, {self.which} validation)")
            print(text, end="", flush=True)
            collate.write_outputs(jobs, metric, text, rows, sweep_dir / self.table, sweep_dir / self.plot)
            print(f"written: {sweep_dir / self.table}" + (f", {sweep_dir / self.plot}" if rows else ""), flush=True)
            hint = collate.missing_metric_hint(jobs, metric, stage, self.which)
            if hint and not every_job_failed:  # (else the failed jobs' lines say it all)
                print(hint, file=sys.stderr)
        except Exception as e:  # noqa: BLE001 (one line instead of Hydra's warning)
            print(f"error: multirun summary of {sweep_dir}: {type(e).__name__}: {e}", file=sys.stderr)
        line = collate.failed_line(jobs)
        if line:
            print(f"{line} (their error lines: {sweep_dir / self.table})", file=sys.stderr)
            raise SystemExit(1)
