"""A CSV logger whose ``metrics.csv`` survives resumes: rows are appended, none is lost, none is doubled.

Lightning's CSVLogger deletes an existing ``metrics.csv`` when its writer starts, so a resumed run kept only
the rows logged after the resume. Here the writer starts from the existing file's header and appends (a new
column rewrites the file with the union of the columns, old rows kept). A run killed after its last checkpoint
had already logged the steps it trains again after ``resume=auto``: the first save of a resumed writer drops the
old rows of those steps (step > the first step logged again; at that step, the rows that share a metric with the
new ones), so each step is in the file once. Every write of the file is atomic (the old rows and the new ones
go to a temp file renamed over it): a full disk or a kill mid-save leaves the previous file whole.
"""
from __future__ import annotations

import csv
import logging
import shutil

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
        """Write the pending rows after the file's: one atomic write (Lightning's appends in place, so a full disk
        could leave a partial row). The old rows are copied as they are, or parsed and written again when the
        header changes or a resumed writer drops the rows it logs again."""
        if not self.metrics:
            return
        path = self.metrics_file_path
        exists = self._fs.isfile(path)
        resumed = getattr(self, "_resumed", False) and exists
        file_keys = list(self.metrics_keys)  # the header of the file on disk
        self._record_new_keys()  # (sorted, as Lightning's writer keeps them)
        old_rows = None  # None: the old file's bytes are kept as they are
        try:
            if exists and (resumed or self.metrics_keys != file_keys):  # (a new column or another order)
                with self._fs.open(path, "r", newline="") as f:
                    old_rows = list(csv.DictReader(f))
                if resumed:
                    old_rows = self._without_rows_logged_again(old_rows)
            with atomic_path(path) as tmp:
                if exists and old_rows is None:
                    shutil.copyfile(path, tmp)
                with open(tmp, "a" if exists and old_rows is None else "w", newline="") as f:
                    writer = csv.DictWriter(f, fieldnames=self.metrics_keys)
                    if old_rows is not None or not exists:
                        writer.writeheader()
                        writer.writerows(old_rows or [])
                    writer.writerows(self.metrics)
        except BaseException:  # the file is the old one: the pending rows and its header stay for the next save
            self.metrics_keys = file_keys
            raise
        self.metrics, self._resumed = [], False

    def _without_rows_logged_again(self, rows: list[dict]) -> list[dict]:
        """``rows`` less the old rows of the steps this resumed run logs again (the pending rows say from which)."""
        first = min(float(m["step"]) for m in self.metrics)
        again = {k for m in self.metrics if float(m["step"]) == first for k, v in m.items() if k != "step"}

        def stale(row: dict) -> bool:
            step = _step(row)
            if step is None or step < first:
                return False
            return step > first or any(row.get(k) not in (None, "") for k in again)

        kept = [r for r in rows if not stale(r)]
        if len(kept) < len(rows):
            log.info("metrics.csv: dropped %d row(s) of steps >= %d logged before the resume (trained again)",
                     len(rows) - len(kept), int(first))
        return kept


class AppendingCSVLogger(CSVLogger):
    """``lightning.pytorch.loggers.CSVLogger`` that appends to an existing ``metrics.csv`` (same arguments)."""

    @property
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _AppendingWriter(log_dir=self.log_dir)
        return self._experiment
