"""The README's command blocks run as written, at ``preset=test`` sizes: the quickstart and "After training".

Each block is read from README.md (its fenced ``bash`` block under the heading) and run as one bash script with
``set -e`` in a temporary folder that links the project's scripts and ``conf/``, so ``outputs/`` is that folder's.
What the test changes, and only this: ``python`` is the suite's interpreter; ``train.py`` lines get
``TEST_ARGS`` appended (the README gives no size, so the test sizes apply); ``make train`` is what the Makefile
runs (``python train.py $(ARGS)``); the placeholders ``RUN`` / ``NAME`` name the runs the quickstart made; and the
lines of ``SKIPPED`` are replaced by a no-op, each with its reason. A line the README adds later runs too, so a
broken doc command fails here; a skipped line that disappears from the README fails the test until removed here.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow
# the README gives no size: a tiny world, 3 frames per scene (predict.py frames=0,2 needs three), one thread
TEST_ARGS = "preset=test threads=1 data.frames_per_scene=3 logger=none"
SCRIPTS = ("train.py", "eval.py", "predict.py", "convert.py", "prepare_data.py", "conf")
SKIPPED = {  # line prefix -> why the test cannot run it
    ". .venv/bin/activate": "the test runs in the suite's own interpreter",
    "tensorboard --logdir": "serves until killed (its Open3D plugin's import: tests/integration/test_daily_use.py)",
    "python eval.py ckpt=RUN/finetuned.pt data=nuscenes": "needs nuScenes at /data/nuscenes",
    "python convert.py from-official": "needs an official UniPAD checkpoint (key mapping: tests/unit/interop)",
}
PRELUDE = r"""
set -eo pipefail
python() { if [ "$1" = train.py ]; then "$PY" "$@" $TEST_ARGS; else "$PY" "$@"; fi; }
make() { [ "$1" = train ] && python train.py; }   # the Makefile's `train: $(PY) train.py $(ARGS)`
"""


def block(heading: str) -> list[str]:
    """The commands (continuations joined) of the first ``bash`` fence after ``heading`` in README.md."""
    text = (ROOT / "README.md").read_text()
    start = text.index(heading)
    fence = text.index("```bash\n", start) + len("```bash\n")
    body = text[fence:text.index("```", fence)]
    return [ln for ln in body.replace("\\\n", " ").splitlines() if ln.strip()]


def run_block(lines: list[str], cwd: Path, placeholders: dict[str, str]) -> tuple[subprocess.CompletedProcess, set]:
    """Run ``lines`` in ``cwd``; returns the process and the SKIPPED prefixes used."""
    used, script = set(), [PRELUDE]
    for line in lines:
        hit = [p for p in SKIPPED if line.lstrip().startswith(p)]
        if hit:
            used.update(hit)
            script.append(f": skipped {hit[0]!r}")
            continue
        for word, value in placeholders.items():
            line = re.sub(rf"\b{word}(?=[/ ]|$)", value, line)
        script.append(line)
    env = {**os.environ, "PY": sys.executable, "TEST_ARGS": TEST_ARGS, "UNIPAD_OUTPUT": str(cwd / "outputs"),
           "UNIPAD_CACHE": os.environ.get("UNIPAD_CACHE", str(ROOT / ".cache" / "unipad"))}
    out = subprocess.run(["bash", "-c", "\n".join(script)], cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=900, check=False)
    return out, used


def test_the_readme_quickstart_and_after_training_blocks_run_as_written(tmp_path):
    for name in SCRIPTS:
        (tmp_path / name).symlink_to(ROOT / name)
    quick, used_q = run_block(block("## Quickstart"), tmp_path, {})
    assert quick.returncode == 0, f"README quickstart failed:\n{quick.stdout[-2000:]}\n{quick.stderr[-3000:]}"
    det = tmp_path / "outputs" / "runs" / "det"
    assert (det / "finetuned.pt").is_file() and list((det / "predict_finetuned").glob("*_bev.png"))
    (pre,) = [p for p in (tmp_path / "outputs" / "runs").iterdir() if (p / "pretrained.pt").is_file()]

    # "After training": RUN / NAME are the quickstart's detection run; the mmdet3d export converts its pre-training
    lines = [ln.replace("to-mmdet3d RUN/", f"to-mmdet3d {pre}/") for ln in block("### After training")]
    lines = [ln.replace("/tmp/world", str(tmp_path / "world")) for ln in lines]  # not the machine's /tmp
    after, used_a = run_block(lines, tmp_path, {"RUN": str(det), "NAME": "det"})
    assert after.returncode == 0, f"README 'After training' failed:\n{after.stdout[-2000:]}\n{after.stderr[-3000:]}"
    assert (det / "eval_checkpoints" / "checkpoints.json").is_file()
    assert list((tmp_path / "world").glob("*.ply")) and (tmp_path / "lidar_encoder_mmdet3d.pth").is_file()
    assert used_q | used_a == set(SKIPPED), f"SKIPPED lines no longer in the README: {set(SKIPPED) - used_q - used_a}"
