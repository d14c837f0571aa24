"""Scene sampling: what each generated frame contains, before rendering.

Two modes share the sampling of lights, colours, floors and cameras:
- ``training_scene``: targets and distractors dropped, thrown or pushed onto a floor, each frame seen from
  a new camera on a hemisphere around them, at moments spread over the simulated fall;
- ``sequence_scene``: one target carried along a scripted path (smooth, fast, behind an occluder board,
  partly out of the frame) in front of a fixed camera, for tracking.
Every scene draws from ``np.random.default_rng((seed, scene_id))``: the same seed gives the same scene
whichever worker or shard makes it, and a resumed run makes exactly the missing ones.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from rgbtrack.data.synth.assets import PoolMesh, indices
from rgbtrack.data.synth.physics import BodySpec, PhysicsScene
from rgbtrack.geometry.se3 import make_T
from rgbtrack.render.types import Light, SceneState


@dataclass
class SceneConfig:
    """Randomisation ranges of gen_data (the ``scene`` config group); metres, degrees where named."""

    width: int = 640
    height: int = 480
    focal: tuple[float, float] = (520.0, 680.0)
    principal_jitter: float = 10.0
    images_per_scene: int = 25
    targets_per_scene: tuple[int, int] = (1, 3)
    distractors_per_scene: tuple[int, int] = (2, 8)
    camera_distance: tuple[float, float] = (0.3, 1.5)
    camera_elevation_deg: tuple[float, float] = (10.0, 80.0)
    look_at_jitter: float = 0.05
    lights: tuple[int, int] = (1, 4)
    light_intensity: tuple[float, float] = (0.3, 1.0)
    ambient: tuple[float, float] = (0.1, 0.45)
    p_floor: float = 0.85
    drop_height: tuple[float, float] = (0.05, 0.35)
    spread: float = 0.15
    throw_speed: tuple[float, float] = (0.0, 1.0)
    spin: float = 6.0
    sim_seconds: float = 1.5
    # sequence mode
    fps: float = 30.0
    segments: list = field(default_factory=lambda: [
        ["smooth", 20], ["fast", 12], ["smooth", 8], ["occlusion", 18], ["smooth", 8], ["leave", 16],
        ["smooth", 8],
    ])
    seq_depth: tuple[float, float] = (0.45, 0.8)


@dataclass
class SynthFrame:
    """One frame to render and write.

    Attributes:
        state: the renderer's input (poses of every pool mesh in the camera frame).
        target_ids: pool indices of the annotated objects, in annotation (gt_id) order.
        obj_ids: their BOP object ids.
        T_cam_world: (4, 4) the camera's extrinsics.
    """

    state: SceneState
    target_ids: list[int]
    obj_ids: list[int]
    T_cam_world: np.ndarray

    @property
    def T_cam_obj(self) -> np.ndarray:
        """(N, 4, 4) poses of the annotated objects."""
        return self.state.T_cam_mesh[self.target_ids]


def scene_rng(seed: int, scene_id: int) -> np.random.Generator:
    return np.random.default_rng((int(seed), int(scene_id)))


WORLD_UP = (0.0, 0.0, 1.0)


def look_at(eye: np.ndarray, target: np.ndarray, up=WORLD_UP) -> np.ndarray:
    """(4, 4) T_world_cam of an OpenCV camera at ``eye`` looking at ``target`` (image y towards -up)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight along up: any x will do
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    return make_T(np.stack([x, np.cross(z, x), z], axis=1), eye)


def sample_intrinsics(rng: np.random.Generator, cfg: SceneConfig) -> np.ndarray:
    f = rng.uniform(*cfg.focal)
    c = np.array([cfg.width, cfg.height]) / 2 - 0.5 + rng.uniform(-1, 1, 2) * cfg.principal_jitter
    return np.array([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1.0]])


def sample_camera(rng: np.random.Generator, cfg: SceneConfig, centre: np.ndarray) -> np.ndarray:
    """T_world_cam on a hemisphere (distance, elevation ranges) around ``centre``, with a random roll."""
    d = rng.uniform(*cfg.camera_distance)
    el = np.radians(rng.uniform(*cfg.camera_elevation_deg))
    az = rng.uniform(0, 2 * np.pi)
    eye = centre + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    T = look_at(eye, centre + rng.normal(0, cfg.look_at_jitter, 3))
    roll = Rotation.from_rotvec([0, 0, rng.uniform(-np.pi / 6, np.pi / 6)]).as_matrix()
    T[:3, :3] = T[:3, :3] @ roll
    return T


def sample_lights(rng: np.random.Generator, cfg: SceneConfig, T_cam_world: np.ndarray,
                  centre: np.ndarray) -> tuple[list[Light], np.ndarray]:
    lights = []
    for _ in range(rng.integers(cfg.lights[0], cfg.lights[1] + 1)):
        d = rng.uniform(0.5, 2.0)
        el = np.radians(rng.uniform(20, 90))
        az = rng.uniform(0, 2 * np.pi)
        p_world = centre + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        tint = rng.uniform(0.8, 1.0, 3)
        lights.append(Light(position=T_cam_world[:3, :3] @ p_world + T_cam_world[:3, 3],
                            color=tint * rng.uniform(*cfg.light_intensity)))
    return lights, np.full(3, rng.uniform(*cfg.ambient))


def sample_colors(rng: np.random.Generator, pool: list[PoolMesh]) -> np.ndarray:
    """(N, 4) per-scene colours: textured meshes stay white (texture unchanged), others random."""
    rgba = np.ones((len(pool), 4))
    for i, p in enumerate(pool):
        if not p.textured:
            rgba[i, :3] = rng.uniform(0.05, 1.0, 3)
    return rgba


class _Frames:
    """Shared bookkeeping: body pool indices, per-scene colours and floor, camera-frame states."""

    def __init__(self, pool: list[PoolMesh], bodies: list[BodySpec], rng: np.random.Generator,
                 cfg: SceneConfig, targets: list[int]) -> None:
        self.pool, self.bodies, self.cfg = pool, bodies, cfg
        self.targets = targets
        self.rgba = sample_colors(rng, pool)
        floors = indices(pool, "floor")
        self.floor = int(rng.choice(floors)) if len(floors) and rng.random() < cfg.p_floor else None
        self.T_world_floor = make_T(Rotation.from_rotvec([0, 0, rng.uniform(0, 2 * np.pi)]).as_matrix(), [0, 0, 0])

    def frame(self, T_world_bodies: np.ndarray, T_world_cam: np.ndarray, K: np.ndarray,
              lights: list[Light], ambient: np.ndarray) -> SynthFrame:
        T_cam_world = np.linalg.inv(T_world_cam)
        n = len(self.pool)
        T_cam_mesh = np.tile(np.eye(4), (n, 1, 1))
        visible = np.zeros(n, bool)
        for spec, T in zip(self.bodies, T_world_bodies, strict=True):
            T_cam_mesh[spec.pool_index] = T_cam_world @ T
            visible[spec.pool_index] = True
        if self.floor is not None:
            T_cam_mesh[self.floor] = T_cam_world @ self.T_world_floor
            visible[self.floor] = True
        state = SceneState(T_cam_mesh=T_cam_mesh, visible=visible, K=K, width=self.cfg.width,
                           height=self.cfg.height, lights=lights, ambient=ambient, rgba=self.rgba)
        return SynthFrame(state=state, target_ids=list(self.targets),
                          obj_ids=[self.pool[t].obj_id for t in self.targets], T_cam_world=T_cam_world)


def training_scene(pool: list[PoolMesh], cfg: SceneConfig, rng: np.random.Generator,
                   n_frames: int) -> Iterator[SynthFrame]:
    """Frames of one physics episode: bodies dropped/thrown/pushed, a new camera for every frame."""
    targets_all, distractors = indices(pool, "target"), indices(pool, "distractor")
    k = rng.integers(cfg.targets_per_scene[0], min(cfg.targets_per_scene[1], len(targets_all)) + 1)
    targets = [int(t) for t in rng.choice(targets_all, size=k, replace=False)]
    n_d = min(len(distractors), rng.integers(cfg.distractors_per_scene[0], cfg.distractors_per_scene[1] + 1))
    chosen = targets + [int(d) for d in rng.choice(distractors, size=n_d, replace=False)]
    push = rng.random() < 0.3  # pushed: start on the floor with a horizontal velocity
    bodies = []
    for i, p in enumerate(chosen):
        r = pool[p].diameter / 2
        xy = rng.uniform(-cfg.spread, cfg.spread, 2)
        z = r + (0.005 if push else rng.uniform(*cfg.drop_height)) + 0.6 * r * i * (not push)
        speed = rng.uniform(*cfg.throw_speed)
        heading = rng.uniform(0, 2 * np.pi)
        v = np.array([np.cos(heading) * speed, np.sin(heading) * speed, 0 if push else rng.uniform(-0.2, 0.5)])
        bodies.append(BodySpec(p, "free", make_T(Rotation.random(rng=rng).as_matrix(), [*xy, z]), v,
                               rng.normal(0, cfg.spin, 3)))
    sim = PhysicsScene(pool, bodies)
    frames = _Frames(pool, bodies, rng, cfg, targets)
    times = np.sort(rng.uniform(0.05, cfg.sim_seconds, n_frames))
    t_now = 0.0
    for t in times:
        if t > t_now:
            sim.step(t - t_now)
        t_now = t
        T_world = sim.poses()
        centre = T_world[: len(targets), :3, 3].mean(axis=0)
        T_world_cam = sample_camera(rng, cfg, centre)
        K = sample_intrinsics(rng, cfg)
        lights, ambient = sample_lights(rng, cfg, np.linalg.inv(T_world_cam), centre)
        yield frames.frame(T_world, T_world_cam, K, lights, ambient)


def _segment_path(rng: np.random.Generator, cfg: SceneConfig, K: np.ndarray, depth: float,
                  diameter: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scripted camera-frame path of the target and the occluder board.

    Returns:
        (F, 3) target centres, (F, 3) target rotation vectors (increments are composed), (F, 3) board
        centres (NaN where the board is away), all in the camera frame.
    """
    f = K[0, 0]
    W, H = cfg.width, cfg.height
    px = depth / f  # metres per pixel at the target's depth
    pos = np.array([(W / 2 - K[0, 2]) * px, (H / 2 - K[1, 2]) * px, depth])
    centres, rotvecs, boards = [], [], []
    for kind, n in cfg.segments:
        n = int(n)
        if kind == "smooth":
            vel = rng.normal(0, 1, 2)
            vel = vel / np.linalg.norm(vel) * rng.uniform(2, 6) * px
            steps = [np.array([*vel, rng.normal(0, 0.001)])] * n
            rates = [np.radians(rng.uniform(1, 3))] * n
        elif kind == "fast":
            d = rng.normal(0, 1, 2)
            d /= np.linalg.norm(d)
            speed = rng.uniform(25, 35) * px
            # out and back so the object stays in view
            steps = [np.array([*(d * speed * (1 if i < n // 2 else -1)), 0.0]) for i in range(n)]
            rates = [np.radians(rng.uniform(9, 12))] * n
        elif kind == "occlusion":
            steps = [np.array([*(rng.normal(0, 1, 2) * px), 0.0])] * n
            rates = [np.radians(1.0)] * n
        elif kind == "leave":
            # towards the nearest horizontal edge until the centre is past it, hold, come back
            uc = K[0, 0] * pos[0] / pos[2] + K[0, 2]
            edge = W + 0.15 * diameter / px if uc > W / 2 else -0.15 * diameter / px
            go = max(1, n // 3)
            dx = (edge - uc) * px / go
            steps = [np.array([dx, 0, 0])] * go + [np.zeros(3)] * (n - 2 * go) + [np.array([-dx, 0, 0])] * go
            rates = [np.radians(2.0)] * n
        else:
            raise ValueError(f"unknown sequence segment {kind!r} (smooth, fast, occlusion, leave)")
        axis = rng.normal(0, 1, 3)
        axis /= np.linalg.norm(axis)
        start = len(centres)
        for step, rate in zip(steps, rates, strict=True):
            pos = pos + step
            centres.append(pos.copy())
            rotvecs.append(axis * rate)
            boards.append(np.full(3, np.nan))
        if kind == "occlusion":
            # slide in over a quarter, cover the middle half, slide out: halfway to the camera
            q = max(1, n // 4)
            side = rng.choice([-1, 1])
            for i in range(n):
                c = centres[start + i]
                los = c * 0.5
                off = W * 0.6 * px * 0.5 * side
                if i < q:
                    x = off * (1 - (i + 1) / q)
                elif i >= n - q:
                    x = off * ((i - (n - q) + 1) / q)
                else:
                    x = 0.0
                boards[start + i] = los + np.array([x, 0, 0])
    return np.array(centres), np.array(rotvecs), np.array(boards)


def sequence_scene(pool: list[PoolMesh], cfg: SceneConfig, rng: np.random.Generator,
                   target: int) -> Iterator[SynthFrame]:
    """Frames of a tracking sequence: the target (pool index) carried along a scripted path."""
    K = sample_intrinsics(rng, cfg)
    depth = rng.uniform(*cfg.seq_depth)
    diameter = pool[target].diameter
    centres, rotvecs, boards = _segment_path(rng, cfg, K, depth, diameter)
    # world: floor at z = 0, the camera 0.4 m above it looking slightly down at the start point
    look = np.array([0.0, 0.0, 0.25])
    el = np.radians(rng.uniform(10, 35))
    az = rng.uniform(0, 2 * np.pi)
    eye = look + depth * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    T_world_cam = look_at(eye, look)
    distractors = indices(pool, "distractor")
    n_d = min(len(distractors), rng.integers(cfg.distractors_per_scene[0], cfg.distractors_per_scene[1] + 1))
    R = Rotation.random(rng=rng).as_matrix()
    T0 = T_world_cam @ make_T(R, centres[0])
    bodies = [BodySpec(target, "held", T0)]
    for d in rng.choice(distractors, size=n_d, replace=False):
        xy = rng.uniform(-0.3, 0.3, 2) + look[:2]
        bodies.append(BodySpec(int(d), "free", make_T(Rotation.random(rng=rng).as_matrix(), [*xy, 0.1]), None, None))
    board = int(indices(pool, "occluder")[0])
    away = make_T(np.eye(3), [0, 0, -5.0])  # below the floor, out of sight
    bodies.append(BodySpec(board, "kinematic", away))
    sim = PhysicsScene(pool, bodies)
    frames = _Frames(pool, bodies, rng, cfg, [target])
    lights, ambient = sample_lights(rng, cfg, np.linalg.inv(T_world_cam), look)
    R_board = T_world_cam[:3, :3]  # board faces the camera
    for i in range(len(centres)):
        R = Rotation.from_rotvec(rotvecs[i]).as_matrix() @ R
        sim.set_target(0, T_world_cam @ make_T(R, centres[i]))
        if np.isfinite(boards[i]).all():
            sim.set_target(len(bodies) - 1, make_T(R_board, (T_world_cam @ np.append(boards[i], 1))[:3]))
        else:
            sim.set_target(len(bodies) - 1, away)
        sim.step(1.0 / cfg.fps)
        yield frames.frame(sim.poses(), T_world_cam, K, lights, ambient)
