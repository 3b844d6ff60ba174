"""The nuScenes info cache: one validated record per keyframe, so training never loads the devkit.

    python -m unipad.data.nuscenes.prepare --root PATH --version v1.0-mini [--out FILE] \
        [--max-sweeps 10] [--on-bad-sample skip|error]

The cache is a pickle ``{"header": {...}, "records": [...]}``: the header holds the format name,
``SCHEMA_VERSION``, the absolute data root, the version, ``max_sweeps``, the fingerprint of the table
files (``tables``: per ``<version>/*.json`` except ``splits.json``, its size, ``mtime_ns`` and the
BLAKE2b-128 of its bytes), the devkit version, the lidarseg label lookup, the scene names and the
list of bad samples (with their problems); the records are ``reader.sample_record`` dicts (plain
values and numpy arrays), sorted by scene name and time, covering every scene of the version
(splits are applied at load time).

The tables are re-checked on every load: a table whose size and ``mtime_ns`` are those recorded is
taken as unchanged (no read); otherwise its hash decides (a copy or ``touch`` with the same bytes is
still the same table). A changed, added or removed table makes the cache stale (``StaleCacheError``,
naming the table): ``ensure_infos`` (what ``data=nuscenes`` calls) then rebuilds it, with one log line.

Resumable: each finished scene is written to ``<out>.parts/`` (atomically: temp file + rename),
so a re-run after an interruption continues with the remaining scenes; the final file is also
written via temp + rename (with the umask's mode), then the parts folder is removed. A cache is refused,
with one line naming the file and what differs, if it was written by another schema version, for another
data root or version, or with fewer sweeps than asked for. Every build holds an exclusive lock on
``<out>.lock`` (``unipad.artifacts.filelock``): processes that need the same missing or stale cache at once, or two
``prepare`` commands on one file, build it one at a time, and the ones that waited load what the first wrote.

The default location ``<cache_dir>/<version>-<hash of the root>-s<max_sweeps>-schema<N>.pkl`` with
``cache_dir`` = ``$UNIPAD_CACHE/nuscenes`` (default ``.cache/unipad/nuscenes``) is where
``data=nuscenes`` looks, so a cache built here is picked up by training.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import pickle
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from unipad.artifacts.checkpoint import atomic_path
from unipad.artifacts.filelock import exclusive_lock
from unipad.data.nuscenes import reader
from unipad.data.nuscenes.validate import BadSampleError, check_lidar_file, check_record

log = logging.getLogger("unipad")

FORMAT = "unipad-nuscenes-infos"
# 2: box length/width order fixed in the reader; 3: lidarseg_lut marks unknown indices; 4: table fingerprint
SCHEMA_VERSION = 4
DEFAULT_MAX_SWEEPS = 10
HEADER_KEYS = ("format", "schema", "root", "version", "max_sweeps", "tables", "devkit", "created", "scenes",
               "lidarseg_lut", "num_records", "bad_samples", "bad_sweeps")
# record key -> (type, shape or None); shapes use -1 for "any length"
RECORD_SCHEMA: dict[str, tuple[type, tuple[int, ...] | None]] = {
    "sample_token": (str, None), "scene_name": (str, None), "scene_token": (str, None), "frame": (int, None),
    "timestamp": (int, None), "lidar_token": (str, None), "lidar_path": (str, None),
    "lidar2ego": (np.ndarray, (4, 4)), "ego2global": (np.ndarray, (4, 4)), "lidar2global": (np.ndarray, (4, 4)),
    "sweeps": (list, None), "cams": (dict, None), "boxes": (np.ndarray, (-1, 9)), "box_labels": (np.ndarray, (-1,)),
    "box_attributes": (np.ndarray, (-1,)), "box_instance_ids": (np.ndarray, (-1,)),
    "num_lidar_pts": (np.ndarray, (-1,)), "num_radar_pts": (np.ndarray, (-1,)),
    "box_velocity_valid": (np.ndarray, (-1,)), "box_tokens": (list, None),
}
CAM_KEYS = ("token", "path", "width", "height", "timestamp", "intrinsic", "cam2ego", "ego2global", "cam2lidar")
SWEEP_KEYS = ("token", "path", "timestamp", "sensor2lidar")


def default_cache_dir() -> Path:
    """``$UNIPAD_CACHE/nuscenes`` (default ``.cache/unipad/nuscenes``), as ``conf/paths`` + ``conf/data/nuscenes``."""
    return Path(os.environ.get("UNIPAD_CACHE", ".cache/unipad")) / "nuscenes"


def default_info_path(cache_dir: str | os.PathLike, root: str | os.PathLike, version: str, max_sweeps: int) -> Path:
    """Auto cache file for (root, version, max_sweeps) under ``cache_dir`` (schema version in the name)."""
    digest = hashlib.sha256(str(Path(root).resolve()).encode()).hexdigest()[:10]
    return Path(cache_dir) / f"{version}-{digest}-s{int(max_sweeps)}-schema{SCHEMA_VERSION}.pkl"


class StaleCacheError(ValueError):
    """A cache whose table files changed since it was built (one line naming the table); rebuild it."""


@dataclass
class InfoCache:
    """A loaded cache: ``records`` are the usable keyframes, ``bad_samples`` the dropped ones."""

    path: Path
    header: dict[str, Any]
    records: list[dict[str, Any]] = field(default_factory=list)

    @property
    def bad_samples(self) -> list[dict[str, Any]]:
        return list(self.header["bad_samples"])

    @property
    def bad_sweeps(self) -> list[dict[str, Any]]:
        return list(self.header["bad_sweeps"])

    @property
    def lidarseg_lut(self) -> np.ndarray | None:
        lut = self.header["lidarseg_lut"]
        return None if lut is None else np.asarray(lut, dtype=np.uint8)


# ----------------------------------------------------------------------------- atomic io


def _atomic_pickle(obj: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)


def _table_hash(path: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def table_fingerprint(root: Path, version: str) -> dict[str, dict[str, Any]]:
    """``{table file name: {"size", "mtime_ns", "blake2b"}}`` of ``<root>/<version>/*.json`` (not ``splits.json``,
    which is read at load time)."""
    out = {}
    for p in sorted((root / version).glob("*.json")):
        if p.name != "splits.json":
            st = p.stat()
            out[p.name] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "blake2b": _table_hash(p)}
    return out


def table_change(recorded: dict[str, dict[str, Any]], root: Path, version: str) -> str | None:
    """What changed in the table files since ``recorded`` (one line naming the first table), or None.

    A table with the recorded size and mtime_ns is not read; any other is hashed and compared."""
    now = {p.name: p for p in (root / version).glob("*.json") if p.name != "splits.json"}
    changed = []
    for name in sorted(set(recorded) | set(now)):
        old, path = recorded.get(name), now.get(name)
        if old is None:
            changed.append(f"table {version}/{name} was added")
        elif path is None:
            changed.append(f"table {version}/{name} was removed")
        else:
            st = path.stat()
            if (st.st_size, st.st_mtime_ns) != (old["size"], old["mtime_ns"]) and _table_hash(path) != old["blake2b"]:
                changed.append(f"table {version}/{name} changed ({old['size']} -> {st.st_size} bytes)")
    if not changed:
        return None
    more = f" (+{len(changed) - 1} more)" if len(changed) > 1 else ""
    return f"{changed[0]}{more} since the cache was built"


def _fingerprint(root: Path, version: str, max_sweeps: int, tables: dict[str, Any]) -> dict[str, Any]:
    return {"format": FORMAT, "schema": SCHEMA_VERSION, "root": str(root), "version": version,
            "max_sweeps": int(max_sweeps), "tables": tables}


# ----------------------------------------------------------------------------- checks


def _differs(path: Path, what: str) -> ValueError:
    return ValueError(f"info cache {path}: {what}; delete it or point data.info_cache elsewhere")


def check_cache(obj: Any, path: Path, root: Path | None, version: str | None, max_sweeps: int = 0) -> InfoCache:
    """Schema-check a loaded cache object against the expected (root, version, sweeps) and, with ``root``,
    the root's table files.

    Raises:
        StaleCacheError: a table file changed since the cache was built (one line naming the table).
        ValueError: one line naming the file and what differs.
    """
    if not isinstance(obj, dict) or not isinstance(obj.get("header"), dict) or obj["header"].get("format") != FORMAT:
        raise _differs(path, f"not a {FORMAT} file")
    h = obj["header"]
    if h.get("schema") != SCHEMA_VERSION:
        raise _differs(path, f"written by schema version {h.get('schema')}, this code reads schema {SCHEMA_VERSION}")
    missing = [k for k in HEADER_KEYS if k not in h]
    if missing:
        raise _differs(path, f"header lacks {missing}")
    if root is not None and h["root"] != str(root):
        raise _differs(path, f"written for data root {h['root']}, not {root}")
    if version is not None and h["version"] != version:
        raise _differs(path, f"written for version {h['version']}, not {version}")
    if root is not None:
        change = table_change(h["tables"], root, h["version"])
        if change:
            raise StaleCacheError(f"info cache {path}: {change}")
    if int(h["max_sweeps"]) < max_sweeps:
        raise _differs(path, f"holds {h['max_sweeps']} earlier sweeps per keyframe, {max_sweeps} are needed "
                             f"(rebuild with --max-sweeps {max_sweeps})")
    records = obj.get("records")
    if not isinstance(records, list) or len(records) != h["num_records"]:
        raise _differs(path, f"expected {h['num_records']} records, found "
                             f"{len(records) if isinstance(records, list) else type(records).__name__}")
    for i, r in enumerate(records):
        problem = _record_problem(r)
        if problem:
            raise _differs(path, f"record {i}: {problem}")
    return InfoCache(path=path, header=h, records=records)


def _record_problem(r: Any) -> str | None:
    if not isinstance(r, dict):
        return f"expected a dict, got {type(r).__name__}"
    for key, (typ, shape) in RECORD_SCHEMA.items():
        if key not in r:
            return f"missing key '{key}'"
        v = r[key]
        if not isinstance(v, typ):
            return f"key '{key}' is {type(v).__name__}, expected {typ.__name__}"
        if shape is not None and (v.ndim != len(shape) or any(s not in (-1, d) for s, d in zip(shape, v.shape))):
            return f"key '{key}' has shape {list(v.shape)}, expected {list(shape)}"
    m = len(r["boxes"])
    for key in ("box_labels", "box_attributes", "box_instance_ids", "num_lidar_pts", "num_radar_pts",
                "box_velocity_valid", "box_tokens"):
        if len(r[key]) != m:
            return f"key '{key}' has {len(r[key])} entries for {m} boxes"
    for name, cam in r["cams"].items():
        if not isinstance(cam, dict) or any(k not in cam for k in CAM_KEYS):
            return f"camera {name}: expected keys {list(CAM_KEYS)}"
    for sw in r["sweeps"]:
        if not isinstance(sw, dict) or any(k not in sw for k in SWEEP_KEYS):
            return f"sweep: expected keys {list(SWEEP_KEYS)}"
    return None


def load_infos(path: str | os.PathLike, root: str | os.PathLike | None = None, version: str | None = None,
               max_sweeps: int = 0) -> InfoCache:
    """Read and schema-check a cache file (see ``check_cache``)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"info cache {path}: no such file (build it with python -m unipad.data.nuscenes.prepare)")
    try:
        with open(path, "rb") as fh:
            obj = pickle.load(fh)
    except Exception as e:  # a damaged pickle raises many types
        raise _differs(path, f"unreadable ({type(e).__name__})") from None
    return check_cache(obj, path, None if root is None else Path(root).resolve(), version, max_sweeps)


# ----------------------------------------------------------------------------- build


def _scene_part(nusc: Any, scene: dict, max_sweeps: int, seg_tokens: set[str] | None, root: Path,
                on_bad_sample: str, bar: Any) -> dict[str, Any]:
    """Records, bad samples and bad sweeps of one scene.

    A bad keyframe file (LiDAR, lidarseg, camera) or calibration makes the sample bad; a bad
    earlier sweep is only removed from that keyframe's sweep list (and listed), since the keyframe
    itself is usable.
    """
    records, bad, bad_sweeps = [], [], []
    for frame, sample in reader.scene_samples(nusc, scene):
        rec = None
        try:
            rec = reader.sample_record(nusc, sample, scene, frame, max_sweeps, seg_tokens)
            problems = check_record(root, rec, cameras=reader.CAMERA_NAMES, sweeps=0)
        except ValueError as e:  # calibration / structure errors: one line naming the table and token
            problems = [str(e)]
        if problems:
            if on_bad_sample == "error":
                more = f" (+{len(problems) - 1} more problems)" if len(problems) > 1 else ""
                raise BadSampleError(f"{problems[0]}{more}")
            bad.append({"sample_token": sample["token"], "scene_name": scene["name"], "problems": problems})
        else:
            kept = []
            for pos, sw in enumerate(rec["sweeps"]):
                sweep_problems = check_lidar_file(root / sw["path"])
                if not sweep_problems:
                    kept.append(sw)
                    continue
                if on_bad_sample == "error":
                    raise BadSampleError(f"{sweep_problems[0]} (sweep {pos + 1} of sample {sample['token']})")
                bad_sweeps.append({"sample_token": sample["token"], "scene_name": scene["name"], "position": pos,
                                   "problem": sweep_problems[0]})
            rec["sweeps"] = kept
            records.append(rec)
        bar.update(1)
    return {"scene": scene["name"], "records": records, "bad": bad, "bad_sweeps": bad_sweeps}


def build_infos(root: str | os.PathLike, version: str, out: str | os.PathLike | None = None,
                max_sweeps: int = DEFAULT_MAX_SWEEPS, on_bad_sample: str = "skip", progress: bool = True) -> InfoCache:
    """Build (or finish building) the info cache of every scene of ``version`` under ``root``.

    Args:
        root: nuScenes data root (holds ``<version>/``, ``samples/`` ...).
        version: table folder, e.g. "v1.0-mini".
        out: cache file, or None = build in memory only (nothing written, no resume).
        max_sweeps: earlier LiDAR sweeps recorded per keyframe.
        on_bad_sample: "skip" = drop bad samples and list them in the header; "error" = raise on the first.
        progress: show a tqdm bar.
    Returns:
        The written cache.
    Raises:
        ValueError: bad root/version, or (``on_bad_sample="error"``) the first bad sample.

    With ``out``, the build holds the lock ``<out>.lock`` (a second build of the same file waits for it).
    """
    if on_bad_sample not in ("skip", "error"):
        raise ValueError(f"on_bad_sample={on_bad_sample!r}: expected 'error' or 'skip'")
    if isinstance(max_sweeps, bool) or int(max_sweeps) != max_sweeps or max_sweeps < 0:
        raise ValueError(f"max_sweeps={max_sweeps!r}: expected an integer >= 0")
    root = reader.check_root(root, version)
    if out is None:
        return _build(root, version, None, max_sweeps, on_bad_sample, progress)
    with exclusive_lock(f"{out}.lock", f"info cache {out}"):
        return _build(root, version, Path(out), max_sweeps, on_bad_sample, progress)


def _build(root: Path, version: str, out: Path | None, max_sweeps: int, on_bad_sample: str,
           progress: bool) -> InfoCache:
    """``build_infos`` once the arguments are checked (and, with ``out``, the lock is held)."""
    from tqdm.auto import tqdm

    tables = table_fingerprint(root, version)  # before the devkit reads them: a later edit makes the cache stale
    nusc = reader.load_devkit(root, version)
    seg_tokens = reader.lidarseg_tokens(nusc)
    scenes = sorted(nusc.scene, key=lambda s: s["name"])
    fp = _fingerprint(root, version, max_sweeps, tables)

    parts_dir = None if out is None else Path(f"{out}.parts")
    done: dict[str, dict[str, Any]] = {}
    if parts_dir is not None and parts_dir.is_dir():
        try:
            same = json.loads((parts_dir / "fingerprint.json").read_text()) == fp
        except (OSError, ValueError):
            same = False
        if not same:
            log.info("info cache: discarding unfinished parts of another build in %s", parts_dir)
            shutil.rmtree(parts_dir)
        else:
            for p in sorted(parts_dir.glob("*.pkl")):
                try:
                    with open(p, "rb") as fh:
                        part = pickle.load(fh)
                    done[part["scene"]] = part
                except Exception:  # a damaged part is rebuilt
                    p.unlink()
            if done:
                log.info("info cache: resuming %s (%d of %d scenes already done)", out, len(done), len(scenes))
    if parts_dir is not None:
        parts_dir.mkdir(parents=True, exist_ok=True)
        with atomic_path(parts_dir / "fingerprint.json") as tmp:
            tmp.write_text(json.dumps(fp))

    total = sum(int(s["nbr_samples"]) for s in scenes)
    initial = sum(len(p["records"]) + len(p["bad"]) for p in done.values())
    with tqdm(total=total, initial=initial, desc=f"nuScenes {version} infos", unit="sample",
              disable=not progress) as bar:
        for i, scene in enumerate(scenes):
            if scene["name"] in done:
                continue
            part = _scene_part(nusc, scene, max_sweeps, seg_tokens, root, on_bad_sample, bar)
            if parts_dir is not None:
                _atomic_pickle(part, parts_dir / f"{i:05d}.pkl")
            done[scene["name"]] = part

    records = [r for s in scenes for r in done[s["name"]]["records"]]
    bad = [b for s in scenes for b in done[s["name"]]["bad"]]
    bad_sweeps = [b for s in scenes for b in done[s["name"]]["bad_sweeps"]]
    import nuscenes

    lut = reader.lidarseg_lookup(nusc)
    header = {**fp, "devkit": getattr(nuscenes, "__version__", "1.2.0"), "created": time.strftime("%Y-%m-%d %H:%M:%S"),
              "scenes": [s["name"] for s in scenes], "lidarseg_lut": None if lut is None else lut.tolist(),
              "num_records": len(records), "bad_samples": bad, "bad_sweeps": bad_sweeps}
    n_boxes = sum(len(r["boxes"]) for r in records)
    n_novel = sum(int((~r["box_velocity_valid"]).sum()) for r in records)
    if n_novel:
        log.info("info cache: %d of %d boxes have no devkit velocity (single annotation or too long a gap); "
                 "stored as (0, 0) with box_velocity_valid=False", n_novel, n_boxes)
    if out is not None:
        _atomic_pickle({"header": header, "records": records}, out)
        shutil.rmtree(parts_dir, ignore_errors=True)
    if bad:
        log.warning("info cache %s: skipped %d bad sample(s): %s", out or "(in memory)", len(bad),
                    "; ".join(f"{b['sample_token']}: {b['problems'][0]}" for b in bad))
    if bad_sweeps:
        log.warning("info cache %s: dropped %d bad sweep(s) from their keyframes' sweep lists: %s",
                    out or "(in memory)", len(bad_sweeps), "; ".join(sorted({b["problem"] for b in bad_sweeps})))
    return InfoCache(path=out if out is not None else Path("<in memory>"), header=header, records=records)


def ensure_infos(root: str | os.PathLike, version: str, path: str | os.PathLike | None, cache_dir: str | None,
                 max_sweeps: int, on_bad_sample: str, progress: bool = True) -> InfoCache:
    """Load the cache at ``path`` (or the auto path under ``cache_dir``); build and write it when absent.

    With neither ``path`` nor ``cache_dir`` the index is built in memory and not written. A cache whose table
    files changed since it was built is rebuilt (one log line naming the table); any other mismatch is refused.
    """
    root = reader.check_root(root, version)
    n_sweeps = max(max_sweeps, DEFAULT_MAX_SWEEPS)
    if path is None and cache_dir is None:
        return build_infos(root, version, None, n_sweeps, on_bad_sample, progress)
    path = Path(path) if path is not None else default_info_path(cache_dir, root, version, n_sweeps)
    if path.is_file():
        try:
            return load_infos(path, root, version, max_sweeps)
        except StaleCacheError:
            pass  # rebuilt below, under the lock
    # one builder at a time: jobs started together (a sweep, parallel benchmark jobs) share the parts folder
    with exclusive_lock(f"{path}.lock", f"info cache {path}"):
        why = "not found"
        if path.is_file():  # maybe built (or rebuilt) by another process while this one waited
            try:
                return load_infos(path, root, version, max_sweeps)
            except StaleCacheError as e:
                why = str(e).split(": ", 1)[1]
        log.info("info cache %s: %s; building it", path, why)
        return _build(root, version, path, n_sweeps, on_bad_sample, progress)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m unipad.data.nuscenes.prepare",
                                description="Build the validated nuScenes keyframe index used by data=nuscenes.")
    p.add_argument("--root", required=True, help="nuScenes data root (holds <version>/, samples/, sweeps/)")
    p.add_argument("--version", default="v1.0-mini", help="table folder: v1.0-mini or v1.0-trainval")
    p.add_argument("--out", default=None, help="cache file (default: the path data=nuscenes looks up)")
    p.add_argument("--max-sweeps", type=int, default=DEFAULT_MAX_SWEEPS,
                   help="earlier LiDAR sweeps recorded per keyframe")
    p.add_argument("--on-bad-sample", default="skip", choices=("skip", "error"),
                   help="skip: drop and list bad samples; error: stop at the first")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        out = args.out or default_info_path(default_cache_dir(), reader.check_root(args.root, args.version),
                                            args.version, args.max_sweeps)
        cache = build_infos(args.root, args.version, out, args.max_sweeps, args.on_bad_sample,
                            progress=not args.quiet)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bad = cache.bad_samples
    print(f"wrote {cache.path}: {len(cache.records)} keyframes of {len(cache.header['scenes'])} scenes, "
          f"{len(bad)} bad sample(s) skipped, {len(cache.bad_sweeps)} bad sweep(s) dropped")
    for b in bad:
        print(f"  bad {b['sample_token']} ({b['scene_name']}): {'; '.join(b['problems'])}")
    for b in cache.bad_sweeps:
        print(f"  bad sweep {b['position'] + 1} of {b['sample_token']} ({b['scene_name']}): {b['problem']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["FORMAT", "SCHEMA_VERSION", "DEFAULT_MAX_SWEEPS", "InfoCache", "StaleCacheError", "default_cache_dir",
           "default_info_path", "table_fingerprint", "table_change", "check_cache", "load_infos", "build_infos",
           "ensure_infos", "main"]
