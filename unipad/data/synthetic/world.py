"""The ``SyntheticWorld`` frame generator: a scene layout placed at a time, seen by the sensor rig.

World frame: the road frame (see :mod:`unipad.data.synthetic.layout`). The ego LiDAR sits
``lidar_height`` above the road with zero pitch and roll, so in every LiDAR frame the road
surface is the plane z = -lidar_height exactly.

The layout of a scene is a pure function of (config, seed, scene); a frame adds the time
t = frame * dt. With ``sweeps`` > 1 a frame also holds the LiDAR's earlier sweeps at
t - k * sweep_dt (k = 1..sweeps-1; ego and objects at that time), motion-compensated into the
frame's LiDAR frame (see ``SyntheticWorld.frame``).
"""
from __future__ import annotations

import collections
import hashlib
import json
import math
from dataclasses import dataclass, fields
from typing import Any, Sequence

import numpy as np

from unipad.data.points import TIME_LAG
from unipad.data.synthetic import sensors as S
from unipad.data.synthetic.layout import SceneLayout, generate_layout

# bump when the generated data changes (invalidates on-disk caches and exports)
# 2: points in the unipad.data.points layout (x, y, z, intensity, time_lag, ring); LiDAR sweeps
# 3: camera and shadow rays cast by the compiled kernels (camera_raycaster=raster, the default)
GENERATOR_VERSION = 3
SWEEP_MIN_DISTANCE = 1.0  # m: sweep points with |x| and |y| below it (sweep's own sensor frame) are dropped
# SyntheticWorld arguments that change how frames are computed, not what they hold (left out of its config)
_RUNTIME_ARGS = ("raycast_threads", "layout_cache_size")


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class FrameState:
    """The scene at one time, in the LiDAR frame of that time, before any sensor is simulated."""

    scene: S.MeshScene
    lidar2world: np.ndarray  # [4, 4] float64
    sun: np.ndarray  # [3] unit vector towards the sun, LiDAR frame
    boxes: np.ndarray  # [O, 9] float64 all objects (x, y, z, l, w, h, yaw, vx, vy), LiDAR frame
    box_labels: np.ndarray  # [O] int64
    instance_ids: np.ndarray  # [O] int64 (row + 1)
    # [V, 3] float64 the scene's vertices, LiDAR frame: the layout's static scenery, then the objects posed at
    # this time; ``scene.attrs`` holds their triangles and per-triangle semantics (static triangles first)
    vertices: np.ndarray


@dataclass(eq=False, repr=False)
class SyntheticWorld:
    """Procedural driving world with a nuScenes-like sensor rig (LiDAR + 6 cameras).

    All arguments are plain values so Hydra can instantiate it from YAML.

    Args:
        image_size: (H, W) camera image size in pixels.
        lidar_azimuth_steps: azimuth samples per revolution.
        lidar_beams: number of LiDAR rings (elevations evenly spaced, top ring first).
        lidar_height: LiDAR height above the road in metres (road = plane z = -lidar_height).
        max_range: LiDAR max range in metres (farther hits are dropped).
        lidar_elevation_deg: (top, bottom) beam elevations in degrees.
        camera_hfov_deg: horizontal field of view of the five 70-degree-class cameras.
        back_camera_hfov_deg: horizontal field of view of CAM_BACK.
        road_length: road length in metres (the ego starts at ``ego_start`` along it).
        curvature_max: largest |road curvature| in 1/m (gently curved roads).
        straight_prob: probability that a scene's road is straight.
        n_objects: objects placed per scene along the whole road (the first 10, one per
            detection class, within ~25 m of the ego's start).
        ego_start: arc length of the ego at frame 0, metres.
        ego_speed_range: (min, max) ego speed in m/s, drawn per scene.
        dt: time between frames in seconds.
        sweeps: LiDAR sweeps per frame including the keyframe (1 = keyframe only; the paper: 10).
        sweep_dt: time between LiDAR sweeps in seconds (nuScenes' LiDAR spins at 20 Hz: 0.05).
        box_range: boxes whose centre is within this xy distance of the LiDAR are returned.
        shadows: cast shadow rays towards the sun for camera shading.
        camera_raycaster: who casts the camera and shadow rays: ``"raster"`` (the compiled kernels of
            ``sensors``, ~3-4x faster) or ``"open3d"`` (Embree); the images differ by float32 rounding and where
            coincident surfaces tie (``sensors.render_cameras``). Without a C compiler ``"raster"`` renders
            with Open3D.
        raycast_threads: Open3D threads per cast (0 = all cores; 1 suits DataLoader workers).
        layout_cache_size: scene layouts kept in memory (per process).
    """

    image_size: Sequence[int] = (96, 176)
    lidar_azimuth_steps: int = 1024
    lidar_beams: int = 32
    lidar_height: float = 1.84
    max_range: float = 70.0
    lidar_elevation_deg: Sequence[float] = (10.0, -30.0)
    camera_hfov_deg: float = 70.0
    back_camera_hfov_deg: float = 110.0
    road_length: float = 400.0
    curvature_max: float = 0.004
    straight_prob: float = 0.4
    n_objects: int = 100
    ego_start: float = 100.0
    ego_speed_range: Sequence[float] = (3.0, 8.0)
    dt: float = 0.5
    sweeps: int = 1
    sweep_dt: float = 0.05
    box_range: float = 60.0
    shadows: bool = True
    camera_raycaster: str = "raster"
    raycast_threads: int = 1
    layout_cache_size: int = 8

    def __post_init__(self) -> None:
        self.image_size = tuple(int(v) for v in self.image_size)
        self.lidar_elevation_deg = tuple(float(v) for v in self.lidar_elevation_deg)
        self.ego_speed_range = tuple(float(v) for v in self.ego_speed_range)
        self._check()
        # every scalar as the type of its default (a YAML 70 is kept as 70.0), so config() and its hash
        # depend on the values, not on how they were written
        for f in fields(self):
            if not isinstance(f.default, tuple):
                setattr(self, f.name, type(f.default)(getattr(self, f.name)))
        elev = self.lidar_elevation_deg
        self.lidar = S.LidarSpec.make(self.lidar_beams, self.lidar_azimuth_steps, elev[0], elev[1], self.max_range)
        self.rig = S.CameraRig.make(self.image_size, self.camera_hfov_deg, self.back_camera_hfov_deg)
        self._layouts: collections.OrderedDict[tuple[int, int], SceneLayout] = collections.OrderedDict()

    def _check(self) -> None:
        """One-line ValueErrors for out-of-range arguments (sequences already converted to tuples)."""
        image_size, elev, speeds = self.image_size, self.lidar_elevation_deg, self.ego_speed_range
        if len(image_size) != 2 or min(image_size) < 8:
            raise ValueError(f"image_size={list(image_size)}: expected (H, W) with both >= 8 pixels")
        for name, lo in (("lidar_azimuth_steps", 8), ("lidar_beams", 2), ("n_objects", 0), ("layout_cache_size", 1),
                         ("raycast_threads", 0), ("sweeps", 1)):
            val = getattr(self, name)
            if int(val) != val or val < lo:
                raise ValueError(f"{name}={val}: expected an integer >= {lo}")
        for name in ("lidar_height", "max_range", "road_length", "dt", "sweep_dt", "box_range"):
            val = getattr(self, name)
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"{name}={val}: expected a positive finite number")
        if len(elev) != 2 or not (90 > elev[0] > elev[1] > -90):
            raise ValueError(f"lidar_elevation_deg={list(elev)}: expected (top, bottom) with 90 > top > bottom > -90")
        for name in ("camera_hfov_deg", "back_camera_hfov_deg"):
            val = getattr(self, name)
            if not 10 <= val <= 170:
                raise ValueError(f"{name}={val}: expected a field of view in [10, 170] degrees")
        if len(speeds) != 2 or not 0 <= speeds[0] <= speeds[1]:
            raise ValueError(f"ego_speed_range={list(speeds)}: expected (min, max) with 0 <= min <= max")
        if not 0 <= self.ego_start <= self.road_length:
            raise ValueError(f"ego_start={self.ego_start}: expected a position within [0, road_length="
                             f"{self.road_length}]")
        if not 0 <= self.curvature_max <= 0.02:
            raise ValueError(f"curvature_max={self.curvature_max}: expected 0 <= curvature_max <= 0.02 1/m "
                             f"(gentle curves)")
        if self.camera_raycaster not in S.RAYCASTERS:
            raise ValueError(f"camera_raycaster={self.camera_raycaster!r}: expected one of {list(S.RAYCASTERS)}")
        if not 0 <= self.straight_prob <= 1:
            raise ValueError(f"straight_prob={self.straight_prob}: expected a probability in [0, 1]")

    # -- identity -------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Constructor arguments that change the generated data (plain JSON types)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name not in _RUNTIME_ARGS:
                value = getattr(self, f.name)
                out[f.name] = list(value) if isinstance(value, tuple) else value
        out["generator_version"] = GENERATOR_VERSION
        return out

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.config(), sort_keys=True).encode()).hexdigest()[:16]

    def __repr__(self) -> str:
        return f"SyntheticWorld({', '.join(f'{k}={v}' for k, v in self.config().items())})"

    @property
    def camera_names(self) -> tuple[str, ...]:
        return S.CAMERA_NAMES

    @staticmethod
    def scene_name(seed: int, scene: int) -> str:
        return f"syn-{int(seed)}-{int(scene):05d}"

    # -- generation -----------------------------------------------------------

    def layout(self, seed: int, scene: int) -> SceneLayout:
        """Time-independent layout of a scene (cached per process, LRU)."""
        key = (int(seed), int(scene))
        if key in self._layouts:
            self._layouts.move_to_end(key)
            return self._layouts[key]
        lay = generate_layout(seed, scene, self.road_length, self.curvature_max, self.straight_prob, self.n_objects,
                              self.ego_start, self.ego_speed_range)
        self._layouts[key] = lay
        while len(self._layouts) > self.layout_cache_size:
            self._layouts.popitem(last=False)
        return lay

    @staticmethod
    def _check_index(name: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name}={value!r}: expected a non-negative integer")
        return int(value)

    def frame_state(self, seed: int, scene: int, frame: int) -> FrameState:
        """Place the ego and every object at t = frame * dt and build the raycasting scene."""
        seed, scene, frame = (self._check_index(n, v) for n, v in (("seed", seed), ("scene", scene), ("frame", frame)))
        return self.state_at(seed, scene, frame * self.dt, f"frame={frame}")

    def state_at(self, seed: int, scene: int, t: float, what: str | None = None) -> FrameState:
        """Place the ego and every object at time ``t`` (s, any sign; frame k is t = k * dt) and build the
        raycasting scene in the LiDAR frame of that time. ``what`` names the request in errors."""
        seed, scene = (self._check_index(n, v) for n, v in (("seed", seed), ("scene", scene)))
        lay = self.layout(seed, scene)
        ego_s = lay.ego_s0 + lay.ego_speed * t
        if not 0.0 <= ego_s <= lay.road.length:
            raise ValueError(
                f"{what or f't={t:g} s'}: the ego (at s={ego_s:.1f} m) would be off the road "
                f"(road_length={lay.road.length:g} m, ego_start={lay.ego_s0:g} m); use fewer frames or sweeps, "
                f"or a longer road"
            )
        road = lay.road
        ego_yaw = float(road.heading(ego_s))
        ego_xy = road.point(ego_s, lay.ego_d)
        rot = _yaw_matrix(ego_yaw)
        lidar2world = np.eye(4)
        lidar2world[:3, :3] = rot
        lidar2world[:3, 3] = [ego_xy[0], ego_xy[1], self.lidar_height]

        # objects at time t (they follow the road at constant speed)
        s_t = lay.obj_s0 + lay.obj_speed * t
        xy = road.point(s_t, lay.obj_d)
        yaw = road.heading(s_t) + lay.obj_yaw_offset
        z = lay.obj_base_z + lay.obj_size[:, 2] / 2
        vel = lay.obj_speed[:, None] * road.tangent(s_t)
        # object vertices: rotate box-local vertices by their object's yaw and translate
        vo = lay.vert_object
        c, sn = np.cos(yaw)[vo], np.sin(yaw)[vo]
        lv = lay.object_mesh.vertices
        ov = np.stack([xy[vo, 0] + c * lv[:, 0] - sn * lv[:, 1], xy[vo, 1] + sn * lv[:, 0] + c * lv[:, 1],
                       z[vo] + lv[:, 2]], axis=1)
        world_v = np.concatenate([lay.static_mesh.vertices, ov])
        lidar_v = (world_v - lidar2world[:3, 3]) @ rot  # R^T (p - t)
        scene_obj = S.MeshScene(lidar_v, lay.attributes, self.raycast_threads)

        centre = np.c_[xy, z] - lidar2world[:3, 3]
        centre = centre @ rot
        v_l = vel @ rot[:2, :2]
        boxes = np.c_[centre, lay.obj_size, _wrap(yaw - ego_yaw), v_l]
        return FrameState(scene_obj, lidar2world, lay.sun_world @ rot, boxes, lay.obj_class.copy(),
                          np.arange(1, len(boxes) + 1, dtype=np.int64), lidar_v)

    def sweep_points(self, seed: int, scene: int, frame: int, lidar2world: np.ndarray) -> list[np.ndarray]:
        """The earlier sweeps of a frame: for k = 1..sweeps-1, the LiDAR at t = frame * dt - k * sweep_dt.

        Each sweep is cast in its own LiDAR frame, loses its returns within ``SWEEP_MIN_DISTANCE``
        (|x| and |y|, like the nuScenes reader and mmdet3d), and is moved into the keyframe's LiDAR
        frame (``lidar2world`` of the keyframe) with time_lag = k * sweep_dt.

        Returns:
            sweeps-1 float32 arrays [P_k, 6] in the ``unipad.data.points`` layout, k = 1 first.
        """
        world2key = np.linalg.inv(lidar2world)
        out = []
        for k in range(1, self.sweeps):
            st = self.state_at(seed, scene, frame * self.dt - k * self.sweep_dt, f"frame={frame}, sweep {k}")
            p = S.cast_lidar(st.scene, self.lidar)["points"]
            p = p[~((np.abs(p[:, 0]) < SWEEP_MIN_DISTANCE) & (np.abs(p[:, 1]) < SWEEP_MIN_DISTANCE))]
            rel = world2key @ st.lidar2world
            p[:, :3] = (p[:, :3].astype(np.float64) @ rel[:3, :3].T + rel[:3, 3]).astype(np.float32)
            p[:, TIME_LAG] = np.float32(k * self.sweep_dt)
            out.append(p)
        return out

    def frame(self, seed: int, scene: int, frame: int, cameras: bool = True, images: bool = True,
              semantics: bool = False) -> dict[str, Any]:
        """Simulate all sensors for one frame.

        Returns a dict of numpy arrays (LiDAR frame of this frame, metres):
            points [P, 6] float32 in the ``unipad.data.points`` layout (x, y, z, intensity 0..255,
            time_lag s, ring 0 = top beam): the keyframe's points, then the earlier sweeps (k = 1
            first) when ``sweeps`` > 1;
            point_labels [P] int64 lidarseg 1..16 for keyframe points, 0 for sweep points (as
            nuScenes: only keyframes are labelled); point_instances [P] int64 (0 = stuff or sweep);
            images [6, 3, H, W] uint8; depth_maps [6, H, W] float32 camera z (0 = sky);
            intrinsics [6, 3, 3], cam2lidar [6, 4, 4], lidar2img [6, 4, 4] float32;
            image_size (H, W) tuple of int; cam_names (list of 6 str);
            boxes [M, 9] float32 (x, y, z, l, w, h, yaw, vx, vy) with absolute velocity
            rotated into the LiDAR frame; box_labels [M] int64 0..9; box_instance_ids [M];
            num_lidar_pts [M] int64 (keyframe points only); lidar2world [4, 4] float64;
            timestamp (s, float); scene (str); scene_index, frame, seed (int).
            With ``images=False`` the cameras are not rendered: the calibrations, image_size and
            cam_names are returned, images and depth_maps are not. With ``cameras=False`` every
            camera key is omitted (LiDAR-only benchmark). With ``semantics`` (and images) also
            semantic_maps [6, H, W] uint8: the lidarseg class 1..16 of each pixel's surface, 0 = sky.
        """
        st = self.frame_state(seed, scene, frame)
        lid = S.cast_lidar(st.scene, self.lidar)
        keep = np.hypot(st.boxes[:, 0], st.boxes[:, 1]) <= self.box_range
        counts = np.bincount(lid["instances"], minlength=len(st.boxes) + 1)[1:]
        points, labels, instances = [lid["points"]], [lid["labels"]], [lid["instances"]]
        for p in self.sweep_points(seed, scene, frame, st.lidar2world):
            points.append(p)
            labels.append(np.zeros(len(p), np.int64))
            instances.append(np.zeros(len(p), np.int64))
        out: dict[str, Any] = {
            "points": np.concatenate(points),
            "point_labels": np.concatenate(labels),
            "point_instances": np.concatenate(instances),
            "boxes": st.boxes[keep].astype(np.float32),
            "box_labels": st.box_labels[keep],
            "box_instance_ids": st.instance_ids[keep],
            "num_lidar_pts": counts[keep].astype(np.int64),
            "lidar2world": st.lidar2world,
            "timestamp": float(frame * self.dt),
            "scene": self.scene_name(seed, scene),
            "scene_index": int(scene),
            "frame": int(frame),
            "seed": int(seed),
        }
        if cameras:
            out.update(intrinsics=self.rig.intrinsics.astype(np.float32), cam2lidar=self.rig.cam2lidar.astype(np.float32),
                       lidar2img=self.rig.lidar2img.astype(np.float32), cam_names=list(S.CAMERA_NAMES),
                       image_size=tuple(self.image_size))
            if images:
                rendered = S.render_cameras(st.scene, self.rig, st.sun, self.shadows, semantics=semantics,
                                            raycaster=self.camera_raycaster)
                out["images"], out["depth_maps"] = rendered[:2]
                if semantics:
                    out["semantic_maps"] = rendered[2]
        return out


__all__ = ["SyntheticWorld", "FrameState", "GENERATOR_VERSION", "SWEEP_MIN_DISTANCE"]
