"""Write one synthetic-world frame as PLY files for Open3D, MeshLab, CloudCompare or any PLY viewer.

Frame: every file is in the LiDAR frame of the requested sample (x forward, y left, z up, metres; the
road is the plane z = -lidar_height), the frame of ``SyntheticWorld.frame(...)["points"]`` and of its
boxes, hence of a model's predictions for that sample. ``lidar2world`` in the index maps it to the
world (road) frame. File names carry ``_lidar_`` and every PLY header has a ``comment frame:`` line.

Files, for ``stem = <scene name>_frame<FFF>`` (e.g. ``syn-0-00003_frame001``):
    <stem>_lidar_points.ply   the LiDAR cloud (keyframe, then earlier sweeps): x y z float32, intensity
                              float32 (0..255), time_lag float32 (s), ring uchar, label uchar (lidarseg
                              0..16, 0 = sweep point), instance int32 (0 = stuff), red green blue uchar
                              (``LIDARSEG_PALETTE`` of the label);
    <stem>_lidar_scenery.ply  static scenery (road, ground, buildings, trees ...) as a triangle mesh;
    <stem>_lidar_objects.ply  every object of the scene posed at this frame (also those beyond
                              ``box_range``, which have no box) as a triangle mesh; both meshes carry
                              vertex colours by semantic class and per-face label / instance / colour;
    <stem>_lidar_scenery_albedo.ply, <stem>_lidar_objects_albedo.ply  (``albedo=True``) the same meshes
                              coloured by their albedo (the cameras' base colour, before texture and light);
    <stem>_lidar_boxes.ply    the ground-truth boxes of the sample (those within ``box_range``) as a line
                              set: 8 corners per box, 12 edges plus a cross on the front face (+x of the
                              box), coloured by class;
    <stem>_index.json         what was written (files, counts), the world config, lidar2world, the
                              palette and the boxes (x, y, z, l, w, h, yaw, vx, vy; class; instance).

The PLY files are binary little-endian, written by the small numpy writer below (no Open3D needed), each
atomically (temp file + ``os.replace``); the index is written last.

CLI::

    python -m unipad.data.synthetic.world_export --out DIR [--seed S --scene N --frame F --albedo]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from unipad.artifacts.checkpoint import atomic_path
from unipad.artifacts.places import check_writable_folder
from unipad.data.classes import DETECTION_CLASSES, DETECTION_TO_LIDARSEG, LIDARSEG_CLASSES, LIDARSEG_PALETTE
from unipad.data.points import INTENSITY, RING, TIME_LAG
from unipad.data.synthetic.world import SyntheticWorld
from unipad.data.transforms import box_corners
from unipad.errors import storage_error

FRAME_NOTE = "LiDAR frame of the sample (x forward, y left, z up, metres; road at z = -lidar_height)"
_PLY_TYPES = {"f4": "float", "f8": "double", "u1": "uchar", "i1": "char", "u2": "ushort", "i2": "short",
              "u4": "uint", "i4": "int"}
# box edges: corner k has sign bits (x, y, z) (``box_corners``); each edge flips one bit; 1-7 and 3-5 cross
# the front face (x = +l/2)
_BOX_EDGES = np.array([(k, k | b) for b in (1, 2, 4) for k in range(8) if not k & b] + [(1, 7), (3, 5)])


# ----------------------------------------------------------------------------- PLY writer


def _atomic_write(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _element(name: str, columns: Mapping[str, np.ndarray], lists: Mapping[str, np.ndarray] | None = None):
    """Header lines and the packed little-endian rows of one PLY element.

    ``columns`` are [K] arrays (one scalar property each); ``lists`` are [K, n] arrays written as
    ``property list uchar <type>`` with the fixed length n (face vertex indices)."""
    fields, header = [], []
    for key, arr in (lists or {}).items():
        arr = np.asarray(arr)
        fields += [(f"{key}_n", "<u1"), (key, f"<{arr.dtype.str[1:]}", arr.shape[1])]
        header.append(f"property list uchar {_PLY_TYPES[arr.dtype.str[1:]]} {key}")
    for key, arr in columns.items():
        fields.append((key, f"<{np.asarray(arr).dtype.str[1:]}"))
        header.append(f"property {_PLY_TYPES[np.asarray(arr).dtype.str[1:]]} {key}")
    count = len(next(iter({**(lists or {}), **columns}.values())))
    rows = np.empty(count, dtype=fields)
    for key, arr in (lists or {}).items():
        rows[f"{key}_n"] = np.asarray(arr).shape[1]
        rows[key] = arr
    for key, arr in columns.items():
        rows[key] = arr
    return [f"element {name} {count}", *header], rows.tobytes()


def write_ply(path: str | os.PathLike, vertex: Mapping[str, np.ndarray], faces: np.ndarray | None = None,
              face_props: Mapping[str, np.ndarray] | None = None, edges: np.ndarray | None = None,
              edge_props: Mapping[str, np.ndarray] | None = None, comments: Sequence[str] = ()) -> Path:
    """Write a binary little-endian PLY atomically; returns its path.

    Args:
        vertex: property name -> [V] array (its dtype is the PLY type: float32 -> float, uint8 -> uchar ...);
            Open3D reads ``x y z``, ``nx ny nz`` and ``red green blue`` (uchar) and skips the rest.
        faces: [F, 3] vertex indices (written as int32) with optional per-face ``face_props`` ([F] arrays).
        edges: [E, 2] vertex indices (``vertex1 vertex2``, int32; a line set) with optional ``edge_props``.
        comments: header comment lines.
    """
    path = Path(path)
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments)]
    body = []
    lines, data = _element("vertex", vertex)
    header += lines
    body.append(data)
    if faces is not None:
        lines, data = _element("face", face_props or {}, {"vertex_indices": np.asarray(faces, dtype=np.int32)})
        header += lines
        body.append(data)
    if edges is not None:
        e = np.asarray(edges, dtype=np.int32).reshape(-1, 2)
        lines, data = _element("edge", {"vertex1": e[:, 0], "vertex2": e[:, 1], **(edge_props or {})})
        header += lines
        body.append(data)
    header.append("end_header")
    _atomic_write(path, ("\n".join(header) + "\n").encode("ascii") + b"".join(body))
    return path


BOX_LINESET_NOTE = "boxes: 8 corners each, 14 edges (12 + a cross on the front face)"


def box_lineset(boxes: np.ndarray, colours: np.ndarray, vertex_offset: int = 0
                ) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, np.ndarray]]:
    """Boxes [N, >=7] (x y z l w h yaw, the frame of the boxes) as a PLY line set: (vertex columns of the 8N
    corners, edges [14N, 2] indexing them from ``vertex_offset``, edge colour columns); ``colours`` [N, 3] uint8."""
    boxes = np.asarray(boxes, dtype=np.float64)
    boxes = boxes.reshape(0, 7) if boxes.size == 0 else boxes
    colours = np.asarray(colours, dtype=np.uint8).reshape(-1, 3)
    corners = box_corners(boxes).reshape(-1, 3).astype(np.float32)
    edges = (np.arange(len(boxes))[:, None, None] * 8 + _BOX_EDGES[None]).reshape(-1, 2) + vertex_offset
    vertex = {"x": corners[:, 0], "y": corners[:, 1], "z": corners[:, 2], **_rgb(np.repeat(colours, 8, 0))}
    return vertex, edges, _rgb(np.repeat(colours, len(_BOX_EDGES), 0))


def _rgb(colours: np.ndarray) -> dict[str, np.ndarray]:
    c = np.asarray(colours, dtype=np.uint8)
    return {"red": c[:, 0], "green": c[:, 1], "blue": c[:, 2]}


# ----------------------------------------------------------------------------- meshes


def _mesh_ply(path: Path, vertices: np.ndarray, triangles: np.ndarray, tri_colour: np.ndarray,
              face_props: dict[str, np.ndarray], comments: list[str]) -> tuple[Path, int, int]:
    """Write only the vertices the triangles use, coloured per vertex from ``tri_colour`` [T, 3] uint8.

    A vertex shared by triangles of different colours cannot carry one colour: then every triangle gets
    its own three vertices (the world's meshes share vertices within one part only, so this is rare)."""
    used, inverse = np.unique(triangles, return_inverse=True)
    v, t = vertices[used], inverse.reshape(-1, 3)
    vc = np.zeros((len(v), 3), np.uint8)
    for k in range(3):
        vc[t[:, k]] = tri_colour
    if not all((vc[t[:, k]] == tri_colour).all() for k in range(3)):
        v, t = v[t].reshape(-1, 3), np.arange(3 * len(t)).reshape(-1, 3)
        vc = np.repeat(tri_colour, 3, axis=0)
    xyz = v.astype(np.float32)
    write_ply(path, {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], **_rgb(vc)}, faces=t,
              face_props={**face_props, **_rgb(tri_colour)}, comments=comments)
    return path, len(v), len(t)


def _check_radius(radius: float | None) -> float | None:
    if radius is None:
        return None
    if isinstance(radius, bool) or not isinstance(radius, (int, float, np.floating, np.integer)) \
            or not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius={radius!r}: expected a positive number of metres or None")
    return float(radius)


def export_world_frame(world: SyntheticWorld, seed: int, scene: int, frame: int, out_dir: str | os.PathLike,
                       albedo: bool = False, radius: float | None = None) -> list[Path]:
    """Write one frame's LiDAR cloud, meshes and ground-truth boxes (all in its LiDAR frame) to ``out_dir``.

    Args:
        world: the world that generated the data to compare with (same config, so the same frame).
        seed, scene, frame: the sample (non-negative integers, as ``SyntheticWorld.frame``).
        out_dir: folder, created if missing; files of other frames in it are kept (names differ per frame).
        albedo: also write the two meshes coloured by albedo.
        radius: keep only mesh triangles with a vertex within this xy distance (m) of the LiDAR
            (None = the whole road); the points and boxes are never cropped.

    Returns:
        the written paths (see the module docstring), the index last.

    Raises:
        ValueError: one line naming the bad argument (also for a frame off the road).
    """
    radius = _check_radius(radius)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir={str(out)!r}: expected a folder, found a file")
    f = world.frame(seed, scene, frame, cameras=False)
    st = world.frame_state(seed, scene, frame)
    n_static = len(world.layout(seed, scene).static_mesh.triangles)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{f['scene']}_frame{int(frame):03d}"
    palette = np.asarray(LIDARSEG_PALETTE, dtype=np.uint8)
    sample = f"{f['scene']} frame {int(frame)} (seed {int(seed)}, scene {int(scene)})"
    comments = [f"frame: {FRAME_NOTE}", f"sample: {sample}", "written by unipad.data.synthetic.world_export"]
    files: list[dict[str, Any]] = []
    written: list[Path] = []

    # the cloud
    p, lab = f["points"], f["point_labels"]
    path = write_ply(out / f"{stem}_lidar_points.ply", {
        "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "intensity": p[:, INTENSITY], "time_lag": p[:, TIME_LAG],
        "ring": p[:, RING].astype(np.uint8), "label": lab.astype(np.uint8),
        "instance": f["point_instances"].astype(np.int32), **_rgb(palette[lab])}, comments=comments)
    written.append(path)
    files.append({"file": path.name, "what": "LiDAR points coloured by lidarseg label", "points": len(p)})

    # the meshes: static scenery, then the objects posed at this frame
    attrs = st.scene.attrs
    keep = np.ones(len(attrs.triangles), bool)
    if radius is not None:
        near = np.hypot(st.vertices[:, 0], st.vertices[:, 1]) <= radius
        keep = near[attrs.triangles].any(axis=1)
    albedo_rgb = np.clip(np.round(attrs.albedo * 255), 0, 255).astype(np.uint8)
    for part, sel in (("scenery", slice(0, n_static)), ("objects", slice(n_static, None))):
        idx = np.nonzero(keep[sel])[0] + (sel.start or 0)
        props = {"label": attrs.label[idx].astype(np.uint8), "instance": attrs.instance[idx].astype(np.int32)}
        variants = [("", palette[attrs.label[idx]], "by lidarseg class")]
        if albedo:
            variants.append(("_albedo", albedo_rgb[idx], "by albedo"))
        for suffix, colour, how in variants:
            path, nv, nt = _mesh_ply(out / f"{stem}_lidar_{part}{suffix}.ply", st.vertices, attrs.triangles[idx],
                                     colour, props, comments)
            written.append(path)
            files.append({"file": path.name, "what": f"{part} triangle mesh coloured {how}", "vertices": nv,
                          "triangles": nt})

    # the ground-truth boxes as a line set
    boxes, blab = f["boxes"].astype(np.float64), f["box_labels"]
    box_colour = palette[np.asarray(DETECTION_TO_LIDARSEG, dtype=np.int64)[blab]]
    vertex, edges, edge_props = box_lineset(boxes, box_colour)
    path = write_ply(out / f"{stem}_lidar_boxes.ply", vertex, edges=edges, edge_props=edge_props,
                     comments=[*comments, BOX_LINESET_NOTE])
    written.append(path)
    files.append({"file": path.name, "what": "ground-truth boxes as a line set coloured by class",
                  "boxes": len(boxes)})

    index = {
        "frame": FRAME_NOTE,
        "sample": {"scene": f["scene"], "seed": int(seed), "scene_index": int(scene), "frame": int(frame),
                   "timestamp": f["timestamp"]},
        "lidar2world": np.asarray(f["lidar2world"]).tolist(),
        "world": world.config(),
        "world_config_hash": world.config_hash(),
        "mesh_radius_m": radius,
        "files": files,
        "palette": {name: list(map(int, c)) for name, c in zip(LIDARSEG_CLASSES, LIDARSEG_PALETTE)},
        "boxes": [{"box": [round(float(v), 5) for v in b], "class": DETECTION_CLASSES[int(c)], "instance": int(i),
                   "num_lidar_pts": int(n)}
                  for b, c, i, n in zip(boxes, blab, f["box_instance_ids"], f["num_lidar_pts"])],
        "box_columns": ["x", "y", "z", "l", "w", "h", "yaw", "vx", "vy"],
    }
    path = out / f"{stem}_index.json"
    _atomic_write(path, (json.dumps(index, indent=1) + "\n").encode())
    written.append(path)
    return written


# ----------------------------------------------------------------------------- CLI


class _OneLineParser(argparse.ArgumentParser):
    """Bad arguments end with one ``error: ...`` line on stderr and exit status 2 (no usage block)."""

    def error(self, message: str):  # type: ignore[override]
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _index_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


def _positive_arg(kind: type):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            value = 0
        if not (value > 0 and np.isfinite(value)):
            raise argparse.ArgumentTypeError(f"expected a positive {kind.__name__}, got {text!r}")
        return value
    return parse


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see the module docstring); returns the exit status."""
    p = _OneLineParser(prog="python -m unipad.data.synthetic.world_export",
                       description="Write one synthetic-world frame (LiDAR frame) as PLY files for Open3D.")
    p.add_argument("--out", help="output folder (required)")
    p.add_argument("--seed", type=_index_arg, default=0)
    p.add_argument("--scene", type=_index_arg, default=0)
    p.add_argument("--frame", type=_index_arg, default=0)
    p.add_argument("--albedo", action="store_true", help="also write the meshes coloured by albedo")
    p.add_argument("--radius", type=_positive_arg(float), default=None,
                   help="keep mesh triangles within this xy distance (m) of the LiDAR (default: all)")
    p.add_argument("--azimuth-steps", type=_positive_arg(int), default=None,
                   help="LiDAR azimuth steps (default: the world's)")
    p.add_argument("--sweeps", type=_positive_arg(int), default=None, help="LiDAR sweeps per frame (default: 1)")
    try:
        args = p.parse_args(argv)
    except SystemExit as stop:
        return int(stop.code or 0)
    if not args.out:
        print("error: argument --out: expected an output folder", file=sys.stderr)
        return 2
    kwargs: dict[str, Any] = {}
    if args.azimuth_steps is not None:
        kwargs["lidar_azimuth_steps"] = args.azimuth_steps
    if args.sweeps is not None:
        kwargs["sweeps"] = args.sweeps
    try:
        check_writable_folder("--out", args.out)  # a file on the way, a read-only place: before any frame is rendered
        paths = export_world_frame(SyntheticWorld(**kwargs), args.seed, args.scene, args.frame, args.out,
                                   albedo=args.albedo, radius=args.radius)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the disk filled up while writing (each PLY is written atomically)
        line = storage_error(err)
        if line is None:
            raise
        print(f"error: {line}", file=sys.stderr)
        return 2
    print(f"wrote {len(paths)} files to {Path(args.out)} (LiDAR frame of the sample): "
          + ", ".join(q.name for q in paths))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["BOX_LINESET_NOTE", "FRAME_NOTE", "box_lineset", "export_world_frame", "main", "write_ply"]
