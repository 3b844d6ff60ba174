"""benchmarks/sparse_floor.py: every sparse conv of a real fine-tune step is timed forward and backward, with the
useful FLOP of its own pairs and channels."""
import json
import sys

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import sparse_floor


def test_the_floor_times_every_sparse_conv_of_a_fine_tune_step(tmp_path):
    out = tmp_path / "floor.json"
    assert sparse_floor.main(["--preset", "test", "--repeats", "1", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    layers = res["layers"]
    assert len(layers) >= 5 and all(r["fwd_s"] > 0 and r["bwd_s"] > 0 and r["pairs"] > 0 for r in layers)
    flop = sum(2 * r["pairs"] * r["c_in"] * r["c_out"] for r in layers)
    assert abs(res["forward"]["gflop"] - flop / 1e9) < 1e-9 and abs(res["backward"]["gflop"] - 2 * flop / 1e9) < 1e-9
    assert res["square_gemm_gflops"] > 0 and all(r["own_shape_gemm_gflops"] > 0 for r in layers)
