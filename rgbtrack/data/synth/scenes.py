"""Scene sampling: what each generated frame contains, before rendering.

Two modes share the sampling of lights, colours, floors and cameras:
- ``training_scene``: targets and distractors dropped, thrown or pushed onto a floor, each frame seen from
  a new camera on a hemisphere around them, at moments spread over the simulated fall;
- ``sequence_scene``: one target carried along a scripted path (smooth, fast, behind an occluder board,
  partly out of the frame) in front of a fixed camera, for tracking.
Every scene draws from ``scene_rng(seed, scene_id, mode)``: the same seed gives the same scene whichever
worker or shard makes it, and a resumed run makes exactly the missing ones. The two modes draw from
separate streams, so sequences never repeat a training scene's look even with the same seed. What a scene
looks like (textures of distractors, floors and the occluder, materials, lights, backgrounds) is drawn per
scene, per frame for backgrounds of training scenes, from procedural patterns and real photographs.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from rgbtrack.config import Configurable
from rgbtrack.data.photos import photo_crop
from rgbtrack.data.synth.assets import PoolMesh, indices
from rgbtrack.data.synth.physics import BodySpec, PhysicsScene
from rgbtrack.data.synth.textures import procedural_background, procedural_texture
from rgbtrack.geometry.se3 import make_T
from rgbtrack.render.types import Light, SceneState


@dataclass
class SceneConfig(Configurable):
    """Randomisation ranges of gen_data (the ``scene`` config group, conf/scene/default.yaml documents each);
    metres, degrees and kelvin where named. Focal lengths are in pixels at 640 px width (scaled with it).
    Ranges ``tuple[x, x]`` are (low, high), drawn uniformly (counts inclusive); ``p_*`` are probabilities;
    ``segments`` lists the sequence path's [kind, frames] (kinds smooth, fast, occlusion, leave).
    Values: conf/scene/default.yaml (``SceneConfig.from_config()``; a ``scene=`` option's node over it)."""

    CONF: ClassVar[tuple[str, str]] = ("scene/default.yaml", "")

    width: int
    height: int
    focal: tuple[float, float]
    principal_jitter: float
    images_per_scene: int
    targets_per_scene: tuple[int, int]
    distractors_per_scene: tuple[int, int]
    camera_distance: tuple[float, float]
    camera_elevation_deg: tuple[float, float]
    camera_roll_deg: float
    look_at_jitter: float
    p_held: float
    held_height: tuple[float, float]
    lights: tuple[int, int]
    p_directional: float
    light_temperature_k: tuple[float, float]
    light_intensity: tuple[float, float]
    ambient: tuple[float, float]
    p_shadow: float
    specular: tuple[float, float]
    shininess: tuple[float, float]
    metallic: tuple[float, float]
    color_shift: float
    p_photo: float
    p_floor: float
    drop_height: tuple[float, float]
    spread: float
    throw_speed: tuple[float, float]
    spin: float
    sim_seconds: float
    # sequence mode
    fps: float
    segments: list
    seq_depth: tuple[float, float]
    seq_elevation_deg: tuple[float, float]
    exposure: tuple[float, float]
    noise_std: tuple[float, float]
    white_balance: float
    gamma: tuple[float, float]


@dataclass
class SynthFrame:
    """One frame to render and write.

    Attributes:
        state: the renderer's input (poses of every pool mesh in the camera frame).
        target_ids: pool indices of the annotated objects, in annotation (gt_id) order.
        obj_ids: their BOP object ids.
        T_cam_world: (4, 4) the camera's extrinsics.
        background: (H, W, 3) uint8 image behind everything rendered.
    """

    state: SceneState
    target_ids: list[int]
    obj_ids: list[int]
    T_cam_world: np.ndarray
    background: np.ndarray

    @property
    def T_cam_obj(self) -> np.ndarray:
        """(N, 4, 4) poses of the annotated objects."""
        return self.state.T_cam_mesh[self.target_ids]


MODE_STREAMS = {"train": 0, "sequence": 1}


def scene_rng(seed: int, scene_id: int, mode: str) -> np.random.Generator:
    """The generator of one scene: one stream per (seed, mode, scene)."""
    return np.random.default_rng((int(seed), MODE_STREAMS[mode], int(scene_id)))


@dataclass
class SceneLook:
    """What one scene looks like beyond poses: a new texture for pool meshes, pool index -> a function
    returning the (S, S, 3) uint8 image (made only for the meshes the scene shows; each from its own seed,
    so what is made does not change the scene's other draws)."""

    textures: dict[int, Callable[[], np.ndarray]]


def sample_texture(rng: np.random.Generator, photos: list[np.ndarray], p_photo: float, size: int) -> np.ndarray:
    """(size, size, 3) uint8: a photograph crop with probability ``p_photo``, else a procedural pattern."""
    if photos and rng.random() < p_photo:
        return photo_crop(rng, photos, size, size)
    return procedural_texture(rng, size)


BACKGROUNDS_PER_SCENE = 4


def frame_background(rng: np.random.Generator, stock: list[np.ndarray]) -> np.ndarray:
    """One of a scene's backgrounds, mirrored and shifted (rolled) at random: a new backdrop every frame for
    the cost of a copy (drawing a background is ~10x dearer).

    stock: (2H, 2W, 3) backgrounds tiled 2 x 2 (``np.tile(b, (2, 2, 1))``): a roll is then a crop, 4x
    cheaper than ``np.roll``. Returns (H, W, 3) uint8.
    """
    img = stock[rng.integers(len(stock))]
    flip_x, flip_y = rng.random() < 0.5, rng.random() < 0.5
    h, w = img.shape[0] // 2, img.shape[1] // 2
    dy, dx = int(rng.integers(h)), int(rng.integers(w))
    # roll(mirror(b), d) == mirror(roll(b, -d)): crop the unmirrored tiling, then mirror with OpenCV (a
    # numpy copy of a mirrored view is ~10x slower)
    sy, sx = (-dy if flip_y else dy) % h, (-dx if flip_x else dx) % w
    crop = img[h - sy : 2 * h - sy, w - sx : 2 * w - sx]
    if flip_x or flip_y:
        return cv2.flip(crop, -1 if flip_x and flip_y else int(flip_x))
    return np.ascontiguousarray(crop)


def _seeded_texture(seed: int, photos: list[np.ndarray], p_photo: float, size: int) -> np.ndarray:
    return sample_texture(np.random.default_rng(seed), photos, p_photo, size)


def sample_background(rng: np.random.Generator, cfg: SceneConfig, photos: list[np.ndarray]) -> np.ndarray:
    """(H, W, 3) uint8 backdrop: a photograph crop with probability ``p_photo``, else a procedural clutter."""
    if photos and rng.random() < cfg.p_photo:
        return photo_crop(rng, photos, cfg.width, cfg.height)
    return procedural_background(rng, cfg.width, cfg.height)


def sample_look(rng: np.random.Generator, pool: list[PoolMesh], cfg: SceneConfig,
                photos: list[np.ndarray]) -> SceneLook:
    """New textures for every textured distractor, the occluder and the floors (targets keep theirs)."""
    textures = {}
    for i, p in enumerate(pool):
        if p.textured and p.kind != "target":
            seed = int(rng.integers(2**63))
            textures[i] = functools.partial(_seeded_texture, seed, photos, cfg.p_photo, p.texture_size)
    return SceneLook(textures)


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
    f = rng.uniform(*cfg.focal) * cfg.width / 640
    c = np.array([cfg.width, cfg.height]) / 2 - 0.5 + rng.uniform(-1, 1, 2) * cfg.principal_jitter
    return np.array([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1.0]])


def sample_camera(rng: np.random.Generator, cfg: SceneConfig, centre: np.ndarray) -> np.ndarray:
    """T_world_cam on a sphere band (distance, elevation ranges; below 0: from under the objects) around
    ``centre``, with a random roll."""
    d = rng.uniform(*cfg.camera_distance)
    el = np.radians(rng.uniform(*cfg.camera_elevation_deg))
    az = rng.uniform(0, 2 * np.pi)
    eye = centre + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    T = look_at(eye, centre + rng.normal(0, cfg.look_at_jitter, 3))
    roll = Rotation.from_rotvec([0, 0, np.radians(rng.uniform(-1, 1) * cfg.camera_roll_deg)]).as_matrix()
    T[:3, :3] = T[:3, :3] @ roll
    return T


def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """(3,) RGB in [0, 1] (max 1) of a black body at ``kelvin`` (Tanner Helland's fit, 1000-40000 K)."""
    t = kelvin / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * np.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    rgb = np.clip([r, g, b], 0, 255) / 255.0
    return rgb / rgb.max()


def sample_lights(rng: np.random.Generator, cfg: SceneConfig, T_cam_world: np.ndarray,
                  centre: np.ndarray) -> tuple[list[Light], np.ndarray]:
    """1-4 point or directional lights around ``centre`` (world), colour temperatures and intensities drawn
    from the config, shadows for the whole scene with probability ``p_shadow``; and the ambient RGB."""
    shadows = rng.random() < cfg.p_shadow
    target = T_cam_world[:3, :3] @ centre + T_cam_world[:3, 3]
    lights = []
    for _ in range(rng.integers(cfg.lights[0], cfg.lights[1] + 1)):
        d = rng.uniform(0.5, 2.0)
        el = np.radians(rng.uniform(20, 90))
        az = rng.uniform(0, 2 * np.pi)
        p_world = centre + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        colour = kelvin_to_rgb(rng.uniform(*cfg.light_temperature_k)) * rng.uniform(*cfg.light_intensity)
        lights.append(Light(position=T_cam_world[:3, :3] @ p_world + T_cam_world[:3, 3], color=colour,
                            directional=bool(rng.random() < cfg.p_directional), cast_shadow=shadows,
                            target=target))
    ambient = rng.uniform(*cfg.ambient) * kelvin_to_rgb(rng.uniform(*cfg.light_temperature_k))
    return lights, ambient


def sample_colors(rng: np.random.Generator, pool: list[PoolMesh], cfg: SceneConfig) -> np.ndarray:
    """(N, 4) per-scene colours: textured meshes a colour shift of their texture within ``color_shift``
    (a tint, white balance of the paint), the others any colour."""
    rgba = np.ones((len(pool), 4))
    for i, p in enumerate(pool):
        if p.textured:
            shift = rng.uniform(1 - cfg.color_shift, 1 + cfg.color_shift, 3)
            rgba[i, :3] = shift / max(1.0, shift.max())
        else:
            rgba[i, :3] = rng.uniform(0.05, 1.0, 3)
    return rgba


def sample_materials(rng: np.random.Generator, n: int, cfg: SceneConfig) -> np.ndarray:
    """(N, 3) per-scene ``MATERIAL_FIELDS`` (specular, shininess, metallic) of each pool mesh."""
    return np.stack([rng.uniform(*cfg.specular, n), rng.uniform(*cfg.shininess, n), rng.uniform(*cfg.metallic, n)],
                    axis=1)


class _Frames:
    """Shared bookkeeping: body pool indices, per-scene colours and floor, camera-frame states."""

    def __init__(self, pool: list[PoolMesh], bodies: list[BodySpec], rng: np.random.Generator,
                 cfg: SceneConfig, targets: list[int]) -> None:
        self.pool, self.bodies, self.cfg = pool, bodies, cfg
        self.targets = targets
        self.rgba = sample_colors(rng, pool, cfg)
        self.materials = sample_materials(rng, len(pool), cfg)
        floors = indices(pool, "floor")
        self.floor = int(rng.choice(floors)) if len(floors) and rng.random() < cfg.p_floor else None
        self.T_world_floor = make_T(Rotation.from_rotvec([0, 0, rng.uniform(0, 2 * np.pi)]).as_matrix(), [0, 0, 0])

    def frame(self, T_world_bodies: np.ndarray, T_world_cam: np.ndarray, K: np.ndarray,
              lights: list[Light], ambient: np.ndarray, background: np.ndarray) -> SynthFrame:
        """The frame's state; the floor is left out when the camera is under it."""
        T_cam_world = np.linalg.inv(T_world_cam)
        n = len(self.pool)
        T_cam_mesh = np.tile(np.eye(4), (n, 1, 1))
        visible = np.zeros(n, bool)
        for spec, T in zip(self.bodies, T_world_bodies, strict=True):
            T_cam_mesh[spec.pool_index] = T_cam_world @ T
            visible[spec.pool_index] = True
        if self.floor is not None and T_world_cam[2, 3] > 0:
            T_cam_mesh[self.floor] = T_cam_world @ self.T_world_floor
            visible[self.floor] = True
        state = SceneState(T_cam_mesh=T_cam_mesh, visible=visible, K=K, width=self.cfg.width,
                           height=self.cfg.height, lights=lights, ambient=ambient, rgba=self.rgba,
                           materials=self.materials)
        return SynthFrame(state=state, target_ids=list(self.targets),
                          obj_ids=[self.pool[t].obj_id for t in self.targets], T_cam_world=T_cam_world,
                          background=background)


def training_scene(pool: list[PoolMesh], cfg: SceneConfig, rng: np.random.Generator, n_frames: int,
                   photos: list[np.ndarray]) -> Iterator[SynthFrame]:
    """Frames of one scene, a new camera and background for every frame: with probability ``p_held`` the
    targets are held in the air (the poses hand-held tracking sees: any orientation, no support), else a
    physics episode of bodies dropped, thrown or pushed onto the floor."""
    targets_all, distractors = indices(pool, "target"), indices(pool, "distractor")
    k = rng.integers(cfg.targets_per_scene[0], min(cfg.targets_per_scene[1], len(targets_all)) + 1)
    targets = [int(t) for t in rng.choice(targets_all, size=k, replace=False)]
    n_d = min(len(distractors), rng.integers(cfg.distractors_per_scene[0], cfg.distractors_per_scene[1] + 1))
    chosen = targets + [int(d) for d in rng.choice(distractors, size=n_d, replace=False)]
    held = rng.random() < cfg.p_held
    push = not held and rng.random() < 0.3  # pushed: start on the floor with a horizontal velocity
    bodies = []
    for i, p in enumerate(chosen):
        r = pool[p].diameter / 2
        xy = rng.uniform(-cfg.spread, cfg.spread, 2)
        R = Rotation.random(rng=rng).as_matrix()
        if held:  # in the air around the first target, each turning slowly on its own
            z = rng.uniform(*cfg.held_height) if i == 0 else bodies[0].T_world[2, 3] + rng.uniform(-0.15, 0.15)
            bodies.append(BodySpec(p, "held", make_T(R, [*xy, max(z, r)])))
            continue
        z = r + (0.005 if push else rng.uniform(*cfg.drop_height)) + 0.6 * r * i * (not push)
        speed = rng.uniform(*cfg.throw_speed)
        heading = rng.uniform(0, 2 * np.pi)
        v = np.array([np.cos(heading) * speed, np.sin(heading) * speed, 0 if push else rng.uniform(-0.2, 0.5)])
        bodies.append(BodySpec(p, "free", make_T(R, [*xy, z]), v, rng.normal(0, cfg.spin, 3)))
    sim = PhysicsScene(pool, bodies)
    frames = _Frames(pool, bodies, rng, cfg, targets)
    stock = [np.tile(sample_background(rng, cfg, photos), (2, 2, 1))
             for _ in range(min(n_frames, BACKGROUNDS_PER_SCENE))]
    times = np.sort(rng.uniform(0.05, cfg.sim_seconds, n_frames))
    spin = [rng.normal(0, 1.0, 3) for _ in bodies]  # held bodies: rad/s
    t_now = 0.0
    for t in times:
        if held:
            for b, spec in enumerate(bodies):
                R_t = Rotation.from_rotvec(spin[b] * t).as_matrix() @ spec.T_world[:3, :3]
                sim.set_target(b, make_T(R_t, spec.T_world[:3, 3]))
        if t > t_now:
            sim.step(t - t_now)
        t_now = t
        T_world = sim.poses()
        centre = T_world[: len(targets), :3, 3].mean(axis=0)
        T_world_cam = sample_camera(rng, cfg, centre)
        K = sample_intrinsics(rng, cfg)
        lights, ambient = sample_lights(rng, cfg, np.linalg.inv(T_world_cam), centre)
        yield frames.frame(T_world, T_world_cam, K, lights, ambient, frame_background(rng, stock))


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


def sequence_scene(pool: list[PoolMesh], cfg: SceneConfig, rng: np.random.Generator, target: int,
                   photos: list[np.ndarray]) -> Iterator[SynthFrame]:
    """Frames of a tracking sequence: the target (pool index) carried along a scripted path in front of a
    fixed camera (one background; seen from below the floor's level, no floor)."""
    K = sample_intrinsics(rng, cfg)
    depth = rng.uniform(*cfg.seq_depth)
    diameter = pool[target].diameter
    centres, rotvecs, boards = _segment_path(rng, cfg, K, depth, diameter)
    # world: floor at z = 0, the camera 0.4 m above it looking slightly down at the start point
    look = np.array([0.0, 0.0, 0.25])
    el = np.radians(rng.uniform(*cfg.seq_elevation_deg))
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
    background = sample_background(rng, cfg, photos)
    R_board = T_world_cam[:3, :3]  # board faces the camera
    for i in range(len(centres)):
        R = Rotation.from_rotvec(rotvecs[i]).as_matrix() @ R
        sim.set_target(0, T_world_cam @ make_T(R, centres[i]))
        if np.isfinite(boards[i]).all():
            sim.set_target(len(bodies) - 1, make_T(R_board, (T_world_cam @ np.append(boards[i], 1))[:3]))
        else:
            sim.set_target(len(bodies) - 1, away)
        sim.step(1.0 / cfg.fps)
        yield frames.frame(sim.poses(), T_world_cam, K, lights, ambient, background)
