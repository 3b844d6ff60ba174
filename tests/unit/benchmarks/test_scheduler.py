"""benchmarks/scheduler.py: jobs start in order as their dependencies allow, never more than ``parallel`` at once;
the first failure starts nothing new, lets the running jobs finish and is raised; a cycle is refused."""
import sys
import threading
import time

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
from scheduler import run_in_order


class Recorder:
    def __init__(self, fail=()):
        self.lock, self.active, self.peak, self.events, self.fail = threading.Lock(), 0, 0, [], set(fail)

    def __call__(self, name):
        with self.lock:
            self.active += 1
            self.peak = max(self.peak, self.active)
            self.events.append(("start", name))
        time.sleep(0.03)
        with self.lock:
            self.active -= 1
            self.events.append(("end", name))
        if name in self.fail:
            raise SystemExit(f"error: {name} failed")
        return name.upper()

    def before(self, a, b):  # a ended before b started
        return self.events.index(("end", a)) < self.events.index(("start", b))


DEPS = {"pre0": [], "pre1": [], "a0": ["pre0"], "b0": ["pre0"], "a1": ["pre1"], "m": ["a0", "a1"]}


def test_dependencies_first_at_most_parallel_at_once_every_result_returned():
    rec = Recorder()
    out = run_in_order(list(DEPS), DEPS.get, rec, parallel=2)
    assert out == {n: n.upper() for n in DEPS}
    assert rec.peak == 2
    for name, deps in DEPS.items():
        assert all(rec.before(d, name) for d in deps), (name, rec.events)


def test_one_at_a_time_keeps_the_given_order():
    rec = Recorder()
    run_in_order(list(DEPS), DEPS.get, rec, parallel=1)
    assert [n for e, n in rec.events if e == "start"] == list(DEPS) and rec.peak == 1


def test_a_dependency_outside_the_names_counts_as_finished():
    rec = Recorder()
    assert run_in_order(["a0", "b0"], DEPS.get, rec, parallel=2) == {"a0": "A0", "b0": "B0"}
    assert rec.peak == 2


def test_the_first_failure_starts_nothing_new_and_is_raised_after_the_running_jobs_finish():
    rec = Recorder(fail={"pre0"})
    with pytest.raises(SystemExit, match="pre0 failed"):
        run_in_order(["pre0", "pre1", "a0", "a1", "m"], DEPS.get, rec, parallel=2)
    started = [n for e, n in rec.events if e == "start"]
    assert started[:2] == ["pre0", "pre1"] and "a0" not in started and "m" not in started
    assert ("end", "pre1") in rec.events  # the job running beside the failure finished


def test_a_cycle_and_a_bad_parallel_are_refused_in_one_line():
    with pytest.raises(SystemExit, match="wait for each other"):
        run_in_order(["x", "y"], {"x": ["y"], "y": ["x"]}.get, Recorder(), parallel=2)
    with pytest.raises(SystemExit, match="--parallel=0: expected at least 1"):
        run_in_order(["x"], lambda n: [], Recorder(), parallel=0)
