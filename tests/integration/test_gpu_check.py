"""The prepared GPU script runs end to end (here on the CPU, small sizes) and records its checks."""
import json
import subprocess
import sys

from tests.conftest import ROOT


def test_gpu_check_quick_on_cpu(tmp_path):
    out = subprocess.run([sys.executable, "benchmarks/gpu_check.py", "--device", "cpu", "--quick", "--sections", "sparse", "heads",
                          "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads((tmp_path / "gpu_check.json").read_text())
    assert res["errors"] == {} and res["info"]["device"] == "cpu"
    same, timed, head = res["rows"]
    assert head["section"] == "heads" and head["case"] == "uvtr" and head["fwd_bwd_s"] > 0
    assert same["max_abs_diff"] == 0.0 and same["ref_max"] > 0
    assert timed["time_s"] > 0 and timed["sites"] == 5000
