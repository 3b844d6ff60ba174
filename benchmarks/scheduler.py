"""Runs a study's jobs, at most N at once, each after the jobs it depends on (benchmarks/camera.py, gain_v2.py,
pretrain_gain.py): on a small machine two one-thread jobs side by side keep both cores busy where one two-thread job
does not (its data loading, validation and process start are mostly single-threaded). The callers record in each
result how many jobs shared the machine (``jobs_in_parallel``), since a job's wall time depends on it."""
from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from typing import Any


def run_in_order(names: Iterable[Hashable], depends_on: Callable[[Hashable], Iterable[Hashable]],
                 run: Callable[[Hashable], Any], parallel: int = 1,
                 on_start: Callable[[Hashable], None] | None = None) -> dict:
    """``{name: run(name)}`` for every name, in the given order as far as dependencies allow: a name starts once
    every name it ``depends_on`` that is among ``names`` has finished (one that is not among them counts as done:
    it finished in an earlier invocation); at most ``parallel`` run at once (``run`` is called from worker
    threads; ``parallel=1`` runs them one after another in order). The first failure starts nothing new, lets the
    running jobs finish and is raised (``SystemExit`` included). ``on_start(name)`` is called as each starts."""
    names = list(names)
    if parallel < 1:
        raise SystemExit(f"error: --parallel={parallel}: expected at least 1")
    planned = set(names)
    if len(planned) != len(names):
        raise ValueError(f"duplicate job names in {names}")
    todo, running, done, failure = list(names), {}, {}, None
    with ThreadPoolExecutor(max_workers=parallel) as pool:
        while (todo and failure is None) or running:
            ready = [n for n in todo if all(d in done or d not in planned for d in depends_on(n))]
            while failure is None and ready and len(running) < parallel:
                name = ready.pop(0)
                todo.remove(name)
                if on_start is not None:
                    on_start(name)
                running[pool.submit(run, name)] = name
            if not running:  # nothing runs and nothing can start: a cycle among the planned jobs
                raise SystemExit(f"error: jobs {todo} wait for each other (a dependency cycle)")
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                name = running.pop(fut)
                try:
                    done[name] = fut.result()
                except BaseException as e:  # noqa: BLE001 - re-raised once the running jobs have finished
                    failure = failure or e
    if failure is not None:
        raise failure
    return done
