"""A pool of CPU worker threads for the compiled kernels (:mod:`unipad.ops.native`, :mod:`unipad.ops.field_mlp`).

ctypes calls (and torch ops) release the GIL, so Python threads run them in parallel. Work submitted
from inside a worker runs inline there (a nested submit could wait on its own saturated pool).
"""
from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch

__all__ = ["map_on_workers"]

PREFIX = "unipad-worker"
_lock = threading.Lock()
_pool: dict = {"threads": 0, "pool": None}
# a forked child (a DataLoader worker) has none of the parent's threads: start a fresh pool there
os.register_at_fork(after_in_child=lambda: _pool.update(threads=0, pool=None))


def _executor(threads: int) -> ThreadPoolExecutor:
    with _lock:
        if _pool["threads"] != threads:
            if _pool["pool"] is not None:
                _pool["pool"].shutdown(wait=False)
            _pool["pool"] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix=PREFIX)
            _pool["threads"] = threads
        return _pool["pool"]


def map_on_workers(fn: Callable[[Any], Any], items: Sequence) -> list:
    """``[fn(item) for item in items]``, one item per worker thread when there are several.

    Runs inline with fewer than 2 items, fewer than 2 intra-op threads (``torch.get_num_threads()``)
    or when called from a worker. Workers run without autograd and in the caller's inference mode
    (both are thread-local; tensors made under ``torch.inference_mode`` can only be written there).
    """
    if len(items) < 2 or torch.get_num_threads() < 2 or threading.current_thread().name.startswith(PREFIX):
        return [fn(item) for item in items]
    inference = torch.is_inference_mode_enabled()

    def work(item):
        with torch.inference_mode(inference), torch.no_grad():
            return fn(item)

    pool = _executor(max(len(items), torch.get_num_threads()))
    return [fut.result() for fut in [pool.submit(work, item) for item in items]]
