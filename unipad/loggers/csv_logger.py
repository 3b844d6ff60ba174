"""A CSV logger whose ``metrics.csv`` survives resumes: rows are appended, none is lost, none is doubled.

Lightning's CSVLogger deletes an existing ``metrics.csv`` when its writer starts, so a resumed run kept only
the rows logged after the resume. Here the writer starts from the existing file's header and appends (a new
column rewrites the file with the union of the columns, old rows kept). A run killed after its last checkpoint
had already logged the steps it trains again after ``resume=auto``: the first save of a resumed writer drops the
old rows of those steps (step > the first step logged again; at that step, the rows that share a metric with the
new ones), so each step is in the file once. Every rewrite is atomic.
"""
from __future__ import annotations

import csv
import logging

from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter

from unipad.artifacts.checkpoint import atomic_path

__all__ = ["AppendingCSVLogger"]
log = logging.getLogger("unipad")


def _step(row: dict) -> float | None:
    try:
        return float(row.get("step") or "nan")
    except ValueError:
        return None


class _AppendingWriter(ExperimentWriter):
    def _check_log_dir_exists(self) -> None:  # keep the previous rows (the parent deletes the file)
        self._resumed = self._fs.isfile(self.metrics_file_path)
        if self._resumed:
            with self._fs.open(self.metrics_file_path, "r", newline="") as f:
                self.metrics_keys = list(next(csv.reader(f), []))

    def save(self) -> None:
        if self.metrics and getattr(self, "_resumed", False):
            self._resumed = False
            self._drop_rows_logged_again()
        super().save()

    def _drop_rows_logged_again(self) -> None:
        """Remove the old rows of the steps this resumed run logs again (the pending rows say from which step)."""
        first = min(float(m["step"]) for m in self.metrics)
        again = {k for m in self.metrics if float(m["step"]) == first for k, v in m.items() if k != "step"}
        with self._fs.open(self.metrics_file_path, "r", newline="") as f:
            rows = list(csv.DictReader(f))

        def stale(row: dict) -> bool:
            step = _step(row)
            if step is None or step < first:
                return False
            return step > first or any(row.get(k) not in (None, "") for k in again)

        kept = [r for r in rows if not stale(r)]
        if len(kept) < len(rows):
            log.info("metrics.csv: dropped %d row(s) of steps >= %d logged before the resume (trained again)",
                     len(rows) - len(kept), int(first))
            self._write_rows(kept, self.metrics_keys)

    def _rewrite_with_new_header(self, fieldnames: list[str]) -> None:
        with self._fs.open(self.metrics_file_path, "r", newline="") as f:
            rows = list(csv.DictReader(f))
        self._write_rows(rows, fieldnames)

    def _write_rows(self, rows: list[dict], fieldnames: list[str]) -> None:
        with atomic_path(self.metrics_file_path) as tmp, open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fieldnames)
            writer.writeheader()
            writer.writerows(rows)


class AppendingCSVLogger(CSVLogger):
    """``lightning.pytorch.loggers.CSVLogger`` that appends to an existing ``metrics.csv`` (same arguments)."""

    @property
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _AppendingWriter(log_dir=self.log_dir)
        return self._experiment
