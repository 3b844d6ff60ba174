"""metrics.csv across a resume: old rows kept, the rows of steps trained again replaced, not doubled."""
import csv

from unipad.loggers.csv_logger import _AppendingWriter


def rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if v != ""} for r in csv.DictReader(f)]


def test_a_resumed_writer_replaces_the_rows_of_steps_it_logs_again(tmp_path):
    first = _AppendingWriter(str(tmp_path))
    for step in range(6):  # the killed run logged steps 0..5; its last checkpoint was at step 3
        first.log_metrics({"train/loss": 10.0 - step}, step=step)
    first.log_metrics({"val/loss": 7.0}, step=3)
    first.save()
    again = _AppendingWriter(str(tmp_path))  # resume=auto: validation of step 3 runs again, then training
    again.log_metrics({"val/loss": 6.5}, step=3)
    again.log_metrics({"train/loss": 5.5, "lr": 0.1}, step=4)
    again.save()
    got = rows(tmp_path / "metrics.csv")
    assert got == [{"train/loss": "10.0", "step": "0"}, {"train/loss": "9.0", "step": "1"},
                   {"train/loss": "8.0", "step": "2"}, {"train/loss": "7.0", "step": "3"},  # not logged again: kept
                   {"val/loss": "6.5", "step": "3"}, {"lr": "0.1", "train/loss": "5.5", "step": "4"}]
    assert not list(tmp_path.glob("*.tmp*"))


def test_a_resume_after_the_last_step_drops_nothing(tmp_path):
    first = _AppendingWriter(str(tmp_path))
    first.log_metrics({"train/loss": 1.0}, step=0)
    first.log_metrics({"train/loss": 0.5}, step=1)
    first.save()
    again = _AppendingWriter(str(tmp_path))
    again.log_metrics({"train/loss": 0.25}, step=2)
    again.save()
    assert [r["step"] for r in rows(tmp_path / "metrics.csv")] == ["0", "1", "2"]


def test_a_save_on_a_full_disk_leaves_the_old_file_whole_and_the_next_save_writes_the_rows(tmp_path, monkeypatch):
    import errno
    import os

    import pytest

    from unipad.artifacts import checkpoint

    w = _AppendingWriter(str(tmp_path))
    w.log_metrics({"train/loss": 1.0}, step=0)
    w.save()
    path = tmp_path / "metrics.csv"
    before = path.read_bytes()
    real = checkpoint.follow_umask

    def full(tmp):  # half the temp file written, then no space (as write() / fsync() raise: no file name)
        os.truncate(tmp, os.path.getsize(tmp) // 2)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    for new in ({"train/loss": 0.5}, {"val/loss": 0.7}):  # an append, then a new column (a rewrite)
        w.log_metrics(new, step=1)
        monkeypatch.setattr(checkpoint, "follow_umask", full)
        with pytest.raises(OSError, match="No space left on device") as e:
            w.save()
        assert e.value.filename == str(path)
        assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["metrics.csv"]
        monkeypatch.setattr(checkpoint, "follow_umask", real)
    w.save()  # space again: the rows kept pending are written
    assert rows(path) == [{"train/loss": "1.0", "step": "0"}, {"train/loss": "0.5", "step": "1"},
                          {"val/loss": "0.7", "step": "1"}]
