"""The field's worker pool: one item per worker thread, inline when single-threaded, caller's modes carried."""
import threading

import torch

from tests.conftest import torch_threads
from unipad.ops import workers
from unipad.ops.workers import map_on_workers


def test_items_run_on_worker_threads_and_nested_calls_inline():
    def probe(i):
        nested = map_on_workers(lambda _: threading.current_thread().name, [0, 1])
        return i, threading.current_thread().name, nested

    with torch_threads(2):
        out = map_on_workers(probe, [0, 1])
    assert [o[0] for o in out] == [0, 1]  # results in item order
    for _, name, nested in out:
        assert name.startswith(workers.PREFIX) and nested == [name, name]


def test_inline_when_single_threaded():
    with torch_threads(1):
        out = map_on_workers(lambda i: threading.current_thread().name, [0, 1])
    assert out == [threading.current_thread().name] * 2


def test_workers_inherit_inference_mode_and_run_without_autograd():
    with torch_threads(2), torch.inference_mode():
        buf = torch.zeros(2, 3)  # an inference tensor: writable only under inference mode

        def fill(i):
            buf[i].add_(i + 1)  # raises outside inference mode
            return torch.is_grad_enabled()

        grad_enabled = map_on_workers(fill, [0, 1])
    assert grad_enabled == [False, False]
    assert buf.tolist() == [[1.0] * 3, [2.0] * 3]
