"""A multirun job's outcome, ``<job folder>/job_status.json``: a failing job is a result, not the end of the sweep.

train.py runs each job of a multirun (``python train.py -m ...``) through :func:`run_sweep_job`, which writes::

    {"status": "ok", "stage": "finetune", "metric": "val/NDS", "value": 0.153}
    {"status": "failed", "error": "error: mask.ratio=1.5: expected a value in (0, 1)", "exit_code": 2}
    {"status": "interrupted", "error": "interrupted by SIGTERM at step 40; resume with resume=auto", "exit_code": 143}

``stage`` is the job's last stage (``pretrain``, or ``finetune`` when the config has a ``finetune`` list,
unipad/app/stages.py), ``metric`` that stage's ``optimized_metric`` and ``value`` its last value (null when the
stage did not log it). ``error`` is the job's one line as a single run prints it (its ``error: ...`` line; for
a bug, ``error: <exception type>: <message>`` after the traceback on stderr) and ``exit_code`` the status a
single run would exit with. sweeps/collate.py and the
multirun-end summary (unipad.sweeps.multirun_summary) read it; a job folder without one is still running,
was killed, or comes from a version before this file.
"""
from __future__ import annotations

import contextlib
import json
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

STATUS_FILE = "job_status.json"
FAILED = ("failed", "interrupted")  # the statuses of a job that did not finish


def write_job_status(job_dir: Path, status: str, **fields) -> None:
    """``{"status": status, **fields}`` as ``job_dir/job_status.json``, atomically."""
    from unipad.artifacts.checkpoint import atomic_path

    with atomic_path(Path(job_dir) / STATUS_FILE) as tmp:
        tmp.write_text(json.dumps({"status": status, **fields}, indent=2))


def read_job_status(job_dir: Path) -> dict | None:
    """The job's status dict; None without a (readable) status file; a garbled one reads as failed."""
    path = Path(job_dir) / STATUS_FILE
    try:
        status = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        return {"status": "failed", "error": f"error: {path}: unreadable ({e})"}
    if not isinstance(status, dict) or not isinstance(status.get("status"), str):
        return {"status": "failed", "error": f"error: {path}: expected an object with a 'status' string"}
    return status


class _LastErrorLine:
    """A stderr stand-in that passes everything through and remembers the last ``error:`` line written
    (how unipad.app.run.guarded_train reports bad input before its SystemExit)."""

    def __init__(self, stream: TextIO) -> None:
        self._stream, self._pending, self.line = stream, "", None

    def write(self, text: str) -> int:
        self._pending += text
        *done, self._pending = self._pending.split("\n")
        for line in done:
            if line.startswith(("error:", "interrupted by ")):
                self.line = line.strip()
        self._pending = self._pending[-10_000:]  # a progress bar's "\r" updates never end a line
        return self._stream.write(text)

    def __getattr__(self, name: str):  # flush, fileno, isatty, encoding ... of the real stream
        return getattr(self._stream, name)


def run_sweep_job(job_dir: Path, run: Callable[[], tuple[str, str, float | None]]) -> float | None:
    """Run one multirun job; ``run()`` returns (stage, metric name, value) and may fail as train.py's single run
    does: a ``ValueError`` (train.py's own checks), ``SystemExit`` after an ``error:`` line (unipad.app.run), or any
    other exception (a bug). A failure is printed as one line on stderr, recorded in ``job_status.json`` and
    returned as None, so the sweep goes on. A run stopped by a signal (exit code 128 + N) is recorded as
    ``interrupted`` and its SystemExit re-raised: SIGTERM / Ctrl-C stop the whole sweep."""
    from unipad.app.bad_input import one_line_error
    from unipad.app.run import _logs_to_hydra

    (Path(job_dir) / STATUS_FILE).unlink(missing_ok=True)  # a job run again in its folder: running, not done
    _logs_to_hydra()  # while sys.stderr is still itself: it drops Lightning's stderr handler by identity
    tail = _LastErrorLine(sys.stderr)
    try:
        with contextlib.redirect_stderr(tail):
            stage, metric, value = run()
    except ValueError as e:
        error, code = f"error: {e}", 2
        print(error, file=sys.stderr)
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) or stop.code is None else 1
        if isinstance(stop.code, str):  # SystemExit("error: ..."): Python would have printed it
            print(stop.code, file=sys.stderr)
        error = tail.line or (stop.code if isinstance(stop.code, str) else f"error: exit status {stop.code}")
        if code is None or code == 0:  # nothing failed
            write_job_status(job_dir, "ok", stage=None, metric=None, value=None)
            return None
        if code > 128:
            write_job_status(job_dir, "interrupted", error=error, exit_code=code)
            raise
    except Exception as e:  # noqa: BLE001 - a bug: keep its traceback, and the sweep's other jobs
        traceback.print_exc()
        error, code = f"error: {type(e).__name__}: {one_line_error(e)}", 1
        print(error, file=sys.stderr)
    else:
        write_job_status(job_dir, "ok", stage=stage, metric=metric, value=value)
        return value
    write_job_status(job_dir, "failed", error=error, exit_code=code)  # the code a single run exits with
    return None
