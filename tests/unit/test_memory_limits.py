"""The memory budget's default bound is the smallest of the machine's free memory, RLIMIT_AS and the cgroup limit.

Under a process or cgroup limit a ray budget that passed against the machine's free memory died in the allocator.
"""
import resource
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from unipad.app import config_checks
from unipad.app.config_checks import memory_limits

GIB = 2**30


def _fake(tmp_path: Path, cgroup_lines: str, files: dict[str, str]) -> tuple[Path, Path]:
    proc, cg = tmp_path / "proc", tmp_path / "cgroup"
    (proc / "self").mkdir(parents=True)
    (proc / "meminfo").write_text(f"MemTotal: {64 * 2**20} kB\nMemAvailable: {32 * 2**20} kB\n")
    (proc / "self" / "status").write_text(f"Name: python\nVmSize: {2 * 2**20} kB\n")
    (proc / "self" / "cgroup").write_text(cgroup_lines)
    for rel, text in files.items():
        (cg / rel).parent.mkdir(parents=True, exist_ok=True)
        (cg / rel).write_text(text)
    return proc, cg


def test_cgroup_v2_memory_max_less_its_usage(tmp_path):
    proc, cg = _fake(tmp_path, "0::/job/step\n", {"job/memory.max": f"{8 * GIB}\n", "job/memory.current": f"{GIB}\n",
                                                   "job/step/memory.max": "max\n", "memory.max": "max\n"})
    got = memory_limits(proc, cg)
    assert got[0] == (32 * GIB, "the available memory")
    assert (7 * GIB, f"the cgroup limit {cg / 'job' / 'memory.max'}") in got and min(got)[0] == 7 * GIB


def test_cgroup_v1_limit_in_bytes_and_no_limit(tmp_path):
    unlimited = "9223372036854771712\n"
    proc, cg = _fake(tmp_path, "4:memory:/docker/abc\n0::/\n",
                     {"memory/memory.limit_in_bytes": f"{4 * GIB}\n", "memory/memory.usage_in_bytes": f"{GIB}\n",
                      "memory/docker/abc/memory.limit_in_bytes": unlimited})
    assert min(memory_limits(proc, cg)) == (3 * GIB, f"the cgroup limit {cg / 'memory' / 'memory.limit_in_bytes'}")
    (cg / "memory" / "memory.limit_in_bytes").write_text(unlimited)
    assert memory_limits(proc, cg) == [(32 * GIB, "the available memory")]


def test_rlimit_as_less_the_address_space_in_use(tmp_path, monkeypatch):
    proc, cg = _fake(tmp_path, "0::/\n", {})
    monkeypatch.setattr(resource, "getrlimit", lambda what: (6 * GIB, resource.RLIM_INFINITY)
                        if what == resource.RLIMIT_AS else (resource.RLIM_INFINITY,) * 2)
    assert min(memory_limits(proc, cg)) == (4 * GIB, "the address space left under RLIMIT_AS (ulimit -v)")


def test_the_budget_check_names_the_smallest_limit(tmp_path, monkeypatch):
    cfg = OmegaConf.create({"task": {"renderer": {}}, "renderer": {"n_samples": 24, "n_importance": 0},
                            "budget": {"rays_per_frame": 200000, "rays_per_view": 32, "max_memory_gb": None},
                            "data": {"batch_size": 1}})
    est, _ = config_checks.render_memory_estimate(cfg)
    monkeypatch.setattr(config_checks, "memory_limits", lambda: [(100 * GIB, "the available memory"),
                                                                (est, "the cgroup limit /sys/fs/cgroup/memory.max")])
    with pytest.raises(ValueError, match=r"more than half the cgroup limit /sys/fs/cgroup/memory\.max \(\d+\.\d GiB\); "
                                         r"lower the ray budget"):
        config_checks.check_memory_budget(cfg)
    monkeypatch.setattr(config_checks, "memory_limits", lambda: [(4 * est, "the available memory")])
    config_checks.check_memory_budget(cfg)  # within half the free memory
