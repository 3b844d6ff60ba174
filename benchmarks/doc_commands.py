"""Every command line of the ``bash`` fences of README.md and docs/*.md, run as written at test sizes.

    python benchmarks/doc_commands.py [--only docs/data.md ...] [--out docs/results/doc_commands.json]
        [--work-dir DIR] [--limit 600]

Each fence runs as one bash script (so a variable a line sets, ``RUN=$(...)``, reaches the next lines) in a
temporary work folder that links the project's scripts, ``conf/`` and the docs (no copies), with
``UNIPAD_OUTPUT`` = its ``outputs/``; every line gets its own status, log and wall time. What this changes, and
only this:
- ``python`` is the project's interpreter; ``train.py`` and ``prepare_data.py`` (which takes train.py's
  overrides) get ``preset=test`` appended (it wins over the line's preset) and the other ``TEST_ARGS`` the line
  does not set itself (one thread, no logger, 3 frames per scene; ``prepare_data.py`` also ``PREPARE_ARGS``: a
  frame cache, which preset=test has none of); ``make train`` is ``python train.py``; every command runs under
  ``timeout --limit``;
- a ``benchmarks/*.py`` line gets its script's quick flag from ``QUICK`` when the line gives no size of its own,
  and is skipped ("long benchmark ...") when it does, or when the script has no quick size;
- placeholders are filled from runs made earlier by this script at ``preset=test`` (``FIXTURES``, each made on
  first need): ``RUN`` / ``NAME`` (a detection fine-tune; ``RUN/pretrained.pt`` and ``PATH`` a pre-training of
  the line's modality and encoder), ``RUN2D`` (a 2D stage), ``cam/`` / ``lidar/`` (camera / LiDAR
  pre-trainings), ``RUN_<tag>`` (the run the line commented ``# <tag>.`` of the same fence made) and
  ``<sweep folder>`` (the newest multirun folder); ``/tmp/`` paths go into the work folder;
- a line starting with a ``SKIPPED`` prefix is not run (its reason is recorded); a ``SERVERS`` line runs for its
  seconds and counts as ok when it is still serving then, without a traceback.
Writes per command: file, line, command, status (ok / failed / skipped), reason (skipped) or the last error line
(failed), seconds; and the seconds each fixture took. ``--only`` replaces the entries of those files in an
existing ``--out`` and keeps the rest.
Prints one line per command and a summary (and the SKIPPED prefixes no doc uses any more); exit 1 when a command
failed. Each fence's logs: ``<work>/logs/<doc>_<line>/<k>.log`` (kept with ``--work-dir``).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINKED = ("train.py", "eval.py", "predict.py", "convert.py", "prepare_data.py", "conf", "benchmarks", "sweeps",
          "unipad", "callbacks", "tests", "Makefile", "pyproject.toml", "README.md", ".venv")
# the docs give no size: tiny worlds, 3 frames per scene (predict.py frames=0,2 needs three), one thread
TEST_ARGS = ("preset=test", "threads=1", "logger=none", "data.frames_per_scene=3")
PREPARE_ARGS = ("data.cache_dir=outputs/frames",)  # preset=test keeps no frame cache, which prepare_data.py fills
SKIPPED = {  # line prefix -> why this script does not run it
    "make test": "the whole test suite (8+ min on 2 cores): CI runs it (.ci/run)",
    "python eval.py ckpt=RUN/finetuned.pt data=nuscenes": "needs nuScenes at /data/nuscenes",
    "python -m unipad.data.nuscenes.prepare": "needs nuScenes at /data/nuscenes",
    "python train.py experiment=paper_pretrain_lidar data=nuscenes": "needs nuScenes at /data/nuscenes",
    "python train.py task=detection modality=camera data=nuscenes": "needs nuScenes at /data/nuscenes",
    "python train.py experiment=paper_abl_detection_camera data=nuscenes": "needs nuScenes at /data/nuscenes",
    "python train.py -m --config-dir sweeps --config-name renderer encoder.init=file":
        "needs an ImageNet ConvNeXt-S checkpoint and nuScenes",
    "python train.py experiment=paper_abl_pretrain_camera encoder.init=file":
        "needs a SparK ImageNet ConvNeXt-S checkpoint (official release)",
    "python train.py modality=camera encoder=convnext_s encoder.init=file":
        "needs an ImageNet / SparK ConvNeXt-S checkpoint (official release)",
    "python convert.py from-official": "needs an official UniPAD checkpoint (key mapping: tests/unit/interop)",
    "python train.py experiment=paper_detection_lidar pretrained=outputs/official/":
        "needs the hand-off the (skipped) from-official line writes",
    "python train.py experiment=paper_abl_detection_camera pretrained=outputs/official_abl/":
        "needs the hand-off the (skipped) from-official line writes",
}
SERVERS = {"tensorboard --logdir": 20}  # line prefix -> seconds it must keep serving
QUICK = {  # benchmark -> (flag appended when the line gives no size, the flags that give one)
    "benchmarks/walk.py": ("", ()),  # about 10 s at its only size (preset=test)
    "benchmarks/pretrain_gain.py": ("--preset quick", ("--preset",)),
    "benchmarks/render.py": ("--quick", ("--quick", "--shapes", "--repeats")),
    "benchmarks/memory.py": ("--quick", ("--quick", "--preset")),
}
LONG = "long benchmark: runs for minutes at its documented size"
FIXTURES = {  # name -> train.py overrides (TEST_ARGS added); {pretrain}: that fixture's folder
    "pretrain": [],
    "detection": ["task=detection", "data=synthetic_nuscenes", "pretrained={pretrain}/pretrained.pt"],
    "stage2d": ["experiment=pretrain2d_semantic", "encoder=convnext_nano"],
    "camera_convnext_nano": ["modality=camera", "encoder=convnext_nano"],
    "camera_convnext_s": ["modality=camera", "encoder=convnext_s"],
}
PRELUDE = r"""
set +e -o pipefail
python() {  # the project's interpreter; train.py / prepare_data.py at test sizes (the line's keys win, but preset)
  local args=("$@") extra="" a b key given
  [ "$1" = prepare_data.py ] && extra=$PREPARE_ARGS
  if [ "$1" = train.py ] || [ "$1" = prepare_data.py ]; then
    for a in $TEST_ARGS $extra; do
      key=${a%%=*}; given=0
      if [ "$key" != preset ]; then for b in "$@"; do [ "${b%%=*}" = "$key" ] && given=1; done; fi
      [ $given = 0 ] && args+=("$a")
    done
  fi
  timeout "$LIMIT" "$PY" "${args[@]}"
}
make() { if [ "$1" = train ]; then python train.py; else echo "error: make $*: not run here" >&2; return 2; fi; }
newest() { local d; d=$(ls -dt "$UNIPAD_OUTPUT/$1"/*/ 2>/dev/null | head -n 1); echo "${d%/}"; }
"""


def bash_lines(text: str) -> list[tuple[int, str]]:
    """(line number, command) of every command in the ```bash fences of ``text``: continuation lines (``\\``)
    joined with one space, blank and comment-only lines dropped, trailing comments kept (bash drops them)."""
    out, inside, start, buf = [], False, 0, ""
    for i, line in enumerate(text.splitlines(), 1):
        if line.strip().startswith("```"):
            inside = line.strip() == "```bash" if not inside else False
            continue
        if not inside or (not buf and (not line.strip() or line.lstrip().startswith("#"))):
            continue
        start = start if buf else i
        if line.rstrip().endswith("\\"):
            buf += line.rstrip()[:-1].strip() + " "
            continue
        out.append((start, (buf + line.strip()).strip()))
        buf = ""
    return out


def fences(text: str) -> list[list[tuple[int, str]]]:
    """The commands of ``text`` grouped by fence (a fence's lines share one shell)."""
    groups, last_close = [], -1
    closes = [i for i, ln in enumerate(text.splitlines(), 1) if ln.strip() == "```"]
    for n, cmd in bash_lines(text):
        close = next(c for c in closes if c > n)
        if close != last_close:
            groups.append([])
            last_close = close
        groups[-1].append((n, cmd))
    return groups


def skip_reason(cmd: str) -> str | None:
    """Why ``cmd`` is not run, or None: a SKIPPED prefix, or a benchmark with no quick size."""
    for prefix, reason in SKIPPED.items():
        if cmd.startswith(prefix):
            return reason
    words = shlex.split(cmd, comments=True)
    if len(words) > 1 and words[0] == "python" and words[1].startswith("benchmarks/"):
        quick = QUICK.get(words[1])
        if quick is None or any(w.split("=")[0] in quick[1] for w in words[2:]):
            return LONG
    return None


def used_skips(cmds: list[str]) -> set[str]:
    return {p for p in SKIPPED for c in cmds if c.startswith(p)}


def _camera_fixture(cmd: str) -> str:
    enc = re.search(r"\bencoder=(\S+)", cmd)
    return f"camera_{enc.group(1) if enc else 'convnext_nano'}"


def _pretraining_for(cmd: str) -> str:
    """The fixture whose pretrained.pt fits ``cmd``: a camera one for camera lines, else the LiDAR one."""
    return _camera_fixture(cmd) if re.search(r"\bmodality=camera\b", cmd) else "pretrain"


def split_comment(cmd: str) -> tuple[str, str]:
    """(code, trailing comment) of one bash line: the first `` #`` outside quotes starts the comment."""
    quote = None
    for i, ch in enumerate(cmd):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or cmd[i - 1].isspace()):
            return cmd[:i], cmd[i:]
    return cmd, ""


def fill(line: str, need) -> str:
    """``line`` with the placeholders of its code (not its comment) replaced; ``need(name)`` returns the folder
    of fixture ``name``."""
    cmd, comment = split_comment(line)
    cmd = re.sub(r"(?<![\w./$-])/tmp/", lambda m: f"{need('tmp')}/", cmd)
    cmd = re.sub(r"\bRUN_(\w+)(?=/)", r"$RUN_\1", cmd)  # set by the hook after the line tagged "# <tag>."
    cmd = cmd.replace("<sweep folder>", "$SWEEP")
    cmd = re.sub(r"(?<![\w./$-])RUN2D(?=/)", lambda m: need("stage2d"), cmd)
    cmd = re.sub(r"(?<![\w./$-])RUN(?=/pretrained\.pt)", lambda m: need(_pretraining_for(cmd)), cmd)
    cmd = re.sub(r"(?<![\w./$-])RUN(?=/|\s|$)", lambda m: need("detection"), cmd)
    cmd = re.sub(r"(?<==)PATH(?=\s|$)", lambda m: need(_pretraining_for(cmd)) + "/pretrained.pt", cmd)
    cmd = re.sub(r"(?<=outputs/runs/)NAME(?=/)", lambda m: Path(need("detection")).name, cmd)
    cmd = re.sub(r"(?<![\w./$-])cam(?=/pretrained\.pt)", lambda m: need(_camera_fixture(cmd)), cmd)
    cmd = re.sub(r"(?<![\w./$-])lidar(?=/pretrained\.pt)", lambda m: need("pretrain"), cmd)
    return cmd + comment


class Work:
    """The temporary work folder: links to the project, outputs/, the fixtures made so far."""

    def __init__(self, folder: Path, limit: int):
        self.dir, self.limit, self.made = folder, limit, {}
        folder.mkdir(parents=True, exist_ok=True)
        for name in LINKED:
            if not (folder / name).exists():
                (folder / name).symlink_to(ROOT / name)
        docs = folder / "docs"  # a folder of links: an atomic write (walk.py --write-doc) replaces a link only
        docs.mkdir(exist_ok=True)
        for p in (ROOT / "docs").iterdir():
            if not (docs / p.name).exists():
                (docs / p.name).symlink_to(p)
        (folder / "tmp").mkdir(exist_ok=True)
        self.env = {**os.environ, "PY": sys.executable, "TEST_ARGS": " ".join(TEST_ARGS),
                    "PREPARE_ARGS": " ".join(PREPARE_ARGS), "LIMIT": str(limit),
                    "UNIPAD_OUTPUT": str(folder / "outputs"), "OMP_NUM_THREADS": "1",
                    "UNIPAD_CACHE": os.environ.get("UNIPAD_CACHE", str(ROOT / ".cache" / "unipad")),
                    "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}

    def need(self, name: str) -> str:
        """The folder of fixture ``name``, made now (at test sizes) if not yet."""
        if name == "tmp":
            return str(self.dir / "tmp")
        if name not in self.made:
            if name not in FIXTURES:
                raise ValueError(f"error: no fixture {name!r} (FIXTURES: {', '.join(FIXTURES)})")
            folder = self.dir / "outputs" / "runs" / f"fixture_{name}"
            if any((folder / f).is_file() for f in ("pretrained.pt", "finetuned.pt")):  # a kept --work-dir
                self.made[name] = {"dir": str(folder), "seconds": 0.0, "ok": True}
                return str(folder)
            deps = {"pretrain": self.need("pretrain")} if any("{pretrain}" in a for a in FIXTURES[name]) else {}
            argv = [sys.executable, "train.py", *(a.format(**deps) for a in FIXTURES[name]), *TEST_ARGS,
                    f"hydra.run.dir={folder}"]
            t0 = time.perf_counter()
            out = subprocess.run(argv, cwd=self.dir, env=self.env, capture_output=True, text=True,
                                 timeout=self.limit, check=False)
            self.made[name] = {"dir": str(folder), "seconds": round(time.perf_counter() - t0, 1),
                               "ok": out.returncode == 0}
            print(f"fixture {name}: {'ok' if out.returncode == 0 else 'FAILED'} "
                  f"({self.made[name]['seconds']} s)", flush=True)
            if out.returncode != 0:
                print(out.stderr[-2000:], file=sys.stderr)
        return self.made[name]["dir"]


def last_error(log: str) -> str:
    """The line of ``log`` that says what went wrong: the last ``error``-ish line, else the last line."""
    lines = [ln.strip() for ln in log.splitlines() if ln.strip()]
    hits = [ln for ln in lines if re.search(r"error|Error|Exception|refused|Traceback", ln)]
    return (hits or lines or ["(no output)"])[-1][:400]


def run_fence(doc: str, cmds: list[tuple[int, str]], work: Work) -> list[dict]:
    """Run one fence's commands in one bash; a row per command."""
    logs = work.dir / "logs" / f"{doc.replace('/', '_')}_{cmds[0][0]}"  # a folder per fence
    logs.mkdir(parents=True, exist_ok=True)
    (logs / "status").unlink(missing_ok=True)
    rows, script = [], [PRELUDE]
    for k, (n, cmd) in enumerate(cmds):
        row = {"file": doc, "line": n, "command": cmd, "status": "skipped", "reason": skip_reason(cmd),
               "seconds": 0.0}
        rows.append(row)
        if row["reason"]:
            continue
        line = fill(cmd, work.need)
        serve = next((s for p, s in SERVERS.items() if cmd.startswith(p)), None)
        if serve:
            line = f"timeout -s INT {serve} {line}"
        words = shlex.split(cmd, comments=True)
        if len(words) > 1 and words[0] == "python" and words[1] in QUICK and QUICK[words[1]][0]:
            line = re.sub(rf"{re.escape(words[1])}", f"{words[1]} {QUICK[words[1]][0]}", line, count=1)
        script += [f'__t=$(date +%s.%N); {{ {line}', f'}} > "{logs}/{k}.log" 2>&1 < /dev/null; __rc=$?',
                   f'echo "{k} $__rc $(date +%s.%N) $__t" >> "{logs}/status"']
        tag = re.match(r"#\s*(\w+)\.\s", split_comment(cmd)[1])
        if tag and words[:2] == ["python", "train.py"]:
            script.append(f"RUN_{tag.group(1)}=$(newest runs)")
        if words[:2] == ["python", "train.py"] and "-m" in words:
            script.append('SWEEP=$(basename "$(newest multirun)")')  # outputs/multirun/$SWEEP
    out = subprocess.run(["bash", "-c", "\n".join(script)], cwd=work.dir, env=work.env, capture_output=True,
                         text=True, timeout=work.limit * max(1, len(cmds)), check=False)
    status = {}
    if (logs / "status").is_file():
        for ln in (logs / "status").read_text().splitlines():
            k, rc, t1, t0 = ln.split()
            status[int(k)] = (int(rc), float(t1) - float(t0))
    for k, row in enumerate(rows):
        if row["reason"]:
            continue
        log = (logs / f"{k}.log").read_text(errors="replace") if (logs / f"{k}.log").is_file() else out.stderr
        rc, seconds = status.get(k, (None, 0.0))
        row["seconds"] = round(seconds, 1)
        serving = any(row["command"].startswith(p) for p in SERVERS) and rc == 124 and "Traceback" not in log
        if rc == 0 or serving:
            row.update(status="ok", reason=None)
        else:
            row.update(status="failed", reason=f"exit {rc}: {last_error(log)}")
    return rows


def doc_files(only: list[str] | None) -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    if only:
        wanted = {(ROOT / o).resolve() for o in only}
        missing = wanted - {f.resolve() for f in files}
        if missing:
            raise SystemExit(f"error: --only {', '.join(map(str, missing))}: not README.md or a docs/*.md file")
        files = [f for f in files if f.resolve() in wanted]
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", help="these doc files only (README.md, docs/x.md)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "doc_commands.json")
    ap.add_argument("--work-dir", type=Path, help="keep the work folder here (default: a temp folder, removed)")
    ap.add_argument("--limit", type=int, default=600, help="seconds one command may run")
    args = ap.parse_args(argv)
    from unipad.artifacts.checkpoint import write_json  # after --help

    files = doc_files(args.only)
    keep = args.work_dir is not None
    folder = args.work_dir.resolve() if keep else Path(tempfile.mkdtemp(prefix="doc_commands_"))
    work, rows, t0 = Work(folder, args.limit), [], time.perf_counter()
    try:
        for path in files:
            doc = path.relative_to(ROOT).as_posix()
            for cmds in fences(path.read_text()):
                for row in run_fence(doc, cmds, work):
                    rows.append(row)
                    print(f"{row['status']:7s} {row['seconds']:6.1f} s  {doc}:{row['line']}  {row['command'][:90]}"
                          + (f"\n{'':17s}{row['reason']}" if row["reason"] else ""), flush=True)
    finally:
        if not keep:
            shutil.rmtree(folder, ignore_errors=True)
    previous = json.loads(args.out.read_text()) if args.only and args.out.is_file() else {}
    done = {r["file"] for r in rows}
    commands = [r for r in previous.get("commands", []) if r["file"] not in done] + rows
    counts = {s: sum(r["status"] == s for r in commands) for s in ("ok", "failed", "skipped")}
    unused = sorted(set(SKIPPED) - used_skips([r["command"] for r in commands])) if not args.only else []
    write_json(args.out, {"date": time.strftime("%Y-%m-%d"), "test_args": list(TEST_ARGS), "counts": counts,
                          "fixtures_s": {**previous.get("fixtures_s", {}),
                                         **{k: v["seconds"] for k, v in work.made.items()}},
                          "unused_skips": unused, "commands": commands})
    print(f"{counts['ok']} ok, {counts['failed']} failed, {counts['skipped']} skipped "
          f"({time.perf_counter() - t0:.0f} s); wrote {args.out}")
    if unused:
        print(f"SKIPPED prefixes no doc uses any more: {unused}")
    return 1 if counts["failed"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
