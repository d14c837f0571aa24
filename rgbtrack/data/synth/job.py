"""A gen_data run: plan scenes, split them over shards and worker processes, render, write, resume.

Unit of work and of atomicity: one scene. A scene is built in a temp folder and renamed into place when
complete, so a killed run leaves no half-written scene; rerunning the same command skips complete scenes,
removes the killed run's temp folders and makes the rest. ``out/rgbtrack_gen.json`` records the settings
that decide the content, and a rerun with other settings into the same folder is refused.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing as mp
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from rgbtrack.data.bop import BopSceneWriter, CameraInfo, GTPose, scene_dir, write_models
from rgbtrack.data.demo_layout import write_demo_frame, write_demo_mesh
from rgbtrack.data.io import atomic_dir, remove_stale_tmp, write_json_atomic
from rgbtrack.data.layouts import BOP_PATHS, DEMO_PATHS, GEN_PATHS, GEN_SPLIT, MM_PER_M, read_gen_manifest, write_cam_K
from rgbtrack.data.objects import ObjectModel, load_object
from rgbtrack.data.photos import photo_library
from rgbtrack.data.synth.assets import PoolMesh, build_pool
from rgbtrack.data.synth.difficulty import sequence_difficulty
from rgbtrack.data.synth.scenes import (
    SceneConfig,
    SceneLook,
    SynthFrame,
    sample_look,
    scene_rng,
    sequence_scene,
    training_scene,
)
from rgbtrack.data.synth.sensor import apply_sensor, motion_blur, sample_sensor
from rgbtrack.data.synth.textures import list_images
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.se3 import rotation_angle

MODES = tuple(GEN_SPLIT)
DEPTH_SCALE = 0.1  # BOP PBR's: depth PNG value * 0.1 = mm
MAX_DEPTH_M = 65535 * DEPTH_SCALE / MM_PER_M
# Bumped when the same settings would make other images: a folder made by another version is not resumed.
GENERATOR_VERSION = 2


class GenDataError(RgbtrackError):
    """Bad gen_data input; the message is one line that names the problem."""


@dataclass
class GenJob:
    """Everything a gen_data run needs (built from the Hydra config by ``rgbtrack.gen_data``).

    Attributes:
        n: images in total (mode=train) or number of sequences (mode=sequence).
        objects: mesh files of the target objects; units: their units ("m", "cm", "mm", "auto").
        workers: processes; shard/num_shards: this run makes scenes with scene_id % num_shards == shard.
        renderer: backend name; backgrounds: optional folder of user images (else procedural).
    """

    n: int
    out: Path
    objects: list[Path]
    units: str = "auto"
    seed: int = 0
    workers: int = 1
    shard: int = 0
    num_shards: int = 1
    mode: str = "train"
    renderer: str = "mujoco"
    renderer_args: dict = field(default_factory=dict)
    backgrounds: Path | None = None
    rgb_ext: str = ".jpg"
    scene: SceneConfig = field(default_factory=SceneConfig.from_config)  # conf/scene/default.yaml
    progress: bool = True

    def validate(self) -> None:
        if self.n <= 0:
            raise GenDataError(f"n must be > 0, got n={self.n}")
        if self.mode not in MODES:
            raise GenDataError(f"unknown mode={self.mode!r} (use {' or '.join(MODES)})")
        if self.workers < 1:
            raise GenDataError(f"workers must be >= 1, got workers={self.workers}")
        if not (self.num_shards >= 1 and 0 <= self.shard < self.num_shards):
            raise GenDataError(f"need 0 <= shard < num_shards, got shard={self.shard} num_shards={self.num_shards}")
        if not self.objects:
            raise GenDataError("objects is empty: give at least one mesh file")
        if self.backgrounds is not None:
            try:
                list_images(self.backgrounds)
            except ValueError as e:
                raise GenDataError(str(e)) from None

    def fingerprint(self) -> dict:
        """The settings that decide what each scene contains (not workers/shards/progress)."""
        return {
            "generator": GENERATOR_VERSION, "mode": self.mode, "seed": self.seed, "units": self.units,
            "renderer": self.renderer, "renderer_args": json.loads(json.dumps(self.renderer_args)),
            "objects": [str(Path(p).resolve()) for p in self.objects], "rgb_ext": self.rgb_ext,
            "backgrounds": None if self.backgrounds is None else str(Path(self.backgrounds).resolve()),
            "scene": json.loads(json.dumps(asdict(self.scene))),
        }


def plan(job: GenJob, sequence_length: int) -> list[tuple[int, int]]:
    """(scene_id, frames) of every scene of the whole run (all shards)."""
    if job.mode == "sequence":
        return [(s, sequence_length) for s in range(job.n)]
    per = job.scene.images_per_scene
    return [(s, min(per, job.n - s * per)) for s in range(math.ceil(job.n / per))]


def scene_complete(out: Path, mode: str, scene_id: int, n_frames: int) -> bool:
    gt = scene_dir(out, GEN_SPLIT[mode], scene_id) / BOP_PATHS["scene_gt"]
    if not gt.is_file():
        return False
    try:
        done = len(json.loads(gt.read_text())) == n_frames
    except (OSError, ValueError):
        return False
    seq_K = out / GEN_PATHS["sequence"].format(scene_id=scene_id) / DEMO_PATHS["cam_K"]
    return done and (mode != "sequence" or seq_K.is_file())


def _prepare_out(job: GenJob) -> None:
    """Create the output folder, check the manifest, write the models once."""
    out = job.out
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{mp.current_process().pid}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise GenDataError(f"{out}: output folder is not writable ({e.strerror})") from None
    fp = job.fingerprint()
    old = read_gen_manifest(out)
    if old is not None:
        if old != fp:
            diff = sorted(k for k in fp if old.get(k) != fp[k])
            raise GenDataError(f"{out} was generated with other settings ({', '.join(diff)}); use a new out=")
    else:
        write_json_atomic(out / GEN_PATHS["manifest"], fp)


def load_objects(job: GenJob) -> list[ObjectModel]:
    return [load_object(p, units=job.units) for p in job.objects]


# ---- worker side: one renderer and one pool per process -------------------------------------------------

_W: dict = {}


def _init_worker(job: GenJob, objects: list[ObjectModel] | None = None) -> None:
    from rgbtrack.render import make_renderer

    objects = objects if objects is not None else load_objects(job)
    pool = build_pool(objects, np.random.default_rng(job.seed))  # same pool in every worker: determinism
    # shadows on where the scene asks for them, unless the renderer group says otherwise
    renderer = make_renderer(job.renderer, **{"shadows": job.scene.p_shadow > 0, **job.renderer_args})
    renderer.set_meshes([p.mesh for p in pool])
    photos = photo_library(job.backgrounds)
    _W.update(job=job, objects=objects, pool=pool, renderer=renderer, photos=photos)


def scene_content(job: GenJob, pool: list[PoolMesh], photos: list[np.ndarray], n_objects: int, scene_id: int,
                  n_frames: int) -> tuple[np.random.Generator, SceneLook, list[SynthFrame]]:
    """Everything scene ``scene_id`` of the job shows, drawn from its own generator (returned: sequences
    draw their sensor noise from it after the frames)."""
    rng = scene_rng(job.seed, scene_id, job.mode)
    look = sample_look(rng, pool, job.scene, photos)
    if job.mode == "train":
        frames = list(training_scene(pool, job.scene, rng, n_frames, photos))
    else:
        frames = list(sequence_scene(pool, job.scene, rng, scene_id % n_objects, photos))
    return rng, look, frames


def apply_look(renderer, look: SceneLook, frames: list[SynthFrame]) -> None:
    """Upload the scene's textures of the meshes its frames show."""
    shown = np.any([f.state.visible for f in frames], axis=0)
    for mesh_id, texture in look.textures.items():
        if shown[mesh_id]:
            renderer.set_texture(mesh_id, texture())


def render_frame(renderer, frame: SynthFrame):
    """Render one frame: (rgb with the background composited, depth, amodal masks, visible masks)."""
    out = renderer.render(frame.state, mask_ids=frame.target_ids, amodal=True)
    rgb, depth = out.rgb[0], out.depth[0]
    rgb = cv2.copyTo(frame.background, (depth == 0).view(np.uint8), rgb)  # ~25x faster than np.copyto(where=)
    # like a depth sensor's range: far floor beyond what the BOP depth PNG holds becomes "no depth"
    depth[depth > MAX_DEPTH_M] = 0.0
    visib = np.stack([out.instance[0] == j + 1 for j in range(len(frame.target_ids))])
    return rgb, depth, out.masks_full[0], visib


def outside_fraction(renderer, frame: SynthFrame, k: int) -> float:
    """Fraction of target k's silhouette that falls outside the image (rendered on a 3x wider canvas)."""
    W, H = frame.state.width, frame.state.height
    A = np.array([[1 / 3, 0, W / 3], [0, 1 / 3, H / 3], [0, 0, 1]])  # full image -> middle third
    t = frame.target_ids[k]
    sil = renderer.render_poses(t, frame.state.T_cam_mesh[t][None], A @ frame.state.K, W, H, rgb=False).instance[0] > 0
    total = sil.sum()
    inside = sil[H // 3 : H // 3 + H // 3, W // 3 : W // 3 + W // 3].sum()
    return float(1 - inside / total) if total else 1.0


def make_scene(task: tuple[int, int]) -> dict:
    """Generate and write one scene; returns its statistics."""
    scene_id, n_frames = task
    job: GenJob = _W["job"]
    pool: list[PoolMesh] = _W["pool"]
    renderer = _W["renderer"]
    cfg = job.scene
    rng, look, frames = scene_content(job, pool, _W["photos"], len(_W["objects"]), scene_id, n_frames)
    apply_look(renderer, look, frames)
    final = scene_dir(job.out, GEN_SPLIT[job.mode], scene_id)
    stats = {"scene_id": scene_id, "frames": 0, "visib": [], "centre_px": [], "rot_deg": [], "outside": []}
    sensor = None
    if job.mode == "sequence":  # a camera's response; training images get it at training time
        sensor = sample_sensor(rng, cfg.exposure, cfg.noise_std, cfg.white_balance, cfg.gamma)
    with contextlib.ExitStack() as stack:
        writer = stack.enter_context(BopSceneWriter(stack.enter_context(atomic_dir(final, overwrite=True)),
                                                    rgb_ext=job.rgb_ext, depth_scale=DEPTH_SCALE))
        seq_tmp = None
        if job.mode == "sequence":
            seq_final = job.out / GEN_PATHS["sequence"].format(scene_id=scene_id)
            seq_tmp = stack.enter_context(atomic_dir(seq_final, overwrite=True))
        # encoding and writing run on a thread (cv2 and file I/O release the GIL) while the next frame renders
        io_thread = stack.enter_context(ThreadPoolExecutor(1))
        pending = []
        R_prev, c_prev = None, None
        for im_id, frame in enumerate(frames):
            rgb, depth, full, visib = render_frame(renderer, frame)
            if sensor is not None:
                c = frame.state.K @ frame.T_cam_obj[0][:3, 3]
                c = c[:2] / c[2]
                if c_prev is not None:
                    rgb = motion_blur(rgb, visib[0], c - c_prev, sensor.exposure)
                rgb = apply_sensor(rgb, sensor, rng)
                c_prev = c
            gts = [GTPose(o, T) for o, T in zip(frame.obj_ids, frame.T_cam_obj, strict=True)]
            camera = CameraInfo(frame.state.K, T_cam_world=frame.T_cam_world)
            pending.append(io_thread.submit(writer.add_frame, im_id, rgb, depth, camera, gts, full, visib))
            stats["frames"] += 1
            if seq_tmp is not None:
                pending.append(io_thread.submit(_write_sequence_frame, seq_tmp, im_id, frame, rgb, depth, visib[0]))
                T = frame.T_cam_obj[0]
                c = frame.state.K @ T[:3, 3]
                stats["centre_px"].append((c[:2] / c[2]).tolist())
                stats["rot_deg"].append(0.0 if R_prev is None else float(np.degrees(rotation_angle(R_prev, T[:3, :3]))))
                stats["outside"].append(outside_fraction(renderer, frame, 0))
                R_prev = T[:3, :3]
        for p in pending:  # re-raises a failed write here, inside the atomic folder
            infos = p.result()
            if infos is not None:
                stats["visib"] += [i.visib_fract for i in infos]
        if seq_tmp is not None:
            obj = _W["objects"][frame.obj_ids[0] - 1]
            write_demo_mesh(seq_tmp, obj.mesh.copy().apply_translation(obj.offset), obj.name)  # the user's frame
            write_cam_K(seq_tmp / DEMO_PATHS["cam_K"], frame.state.K)
            stats["difficulty"] = sequence_difficulty(stats["centre_px"], stats["rot_deg"], stats["visib"],
                                                      stats["outside"])
    return stats


def _write_sequence_frame(seq_dir: Path, i: int, frame: SynthFrame, rgb, depth, mask) -> None:
    """FoundationPose demo layout: the first mask only (the tracker's input), poses in the user's frame."""
    obj = _W["objects"][frame.obj_ids[0] - 1]
    write_demo_frame(seq_dir, i, rgb, depth_m=depth, mask=mask if i == 0 else None,
                     T_cam_obj=obj.to_user(frame.T_cam_obj[0]))


def prepare(job: GenJob) -> list[ObjectModel]:
    """Check the job, load its objects (failing on a bad mesh before any worker starts), make or check the
    output folder and write the BOP models; returns the objects."""
    job.validate()
    objects = load_objects(job)
    _prepare_out(job)
    write_models(job.out / BOP_PATHS["models_dir"], {i + 1: o.mesh for i, o in enumerate(objects)},
                 {i + 1: o.models_info() for i, o in enumerate(objects)})
    return objects


def run(job: GenJob) -> dict:
    """Run (or resume) the job; returns the summary printed by the CLI."""
    t0 = time.perf_counter()
    objects = prepare(job)
    seq_len = sum(int(n) for _, n in job.scene.segments)
    tasks = [t for t in plan(job, seq_len) if t[0] % job.num_shards == job.shard]
    for parent in (job.out / GEN_SPLIT[job.mode], job.out / GEN_PATHS["sequences"]):
        remove_stale_tmp(parent)
    todo = [t for t in tasks if not scene_complete(job.out, job.mode, *t)]
    skipped = sum(n for _, n in tasks) - sum(n for _, n in todo)
    results = []
    bar = tqdm(total=sum(n for _, n in tasks), initial=skipped, unit="img", desc="gen_data",
               disable=not job.progress, dynamic_ncols=True)
    if job.workers == 1 or len(todo) <= 1:
        _init_worker(job, objects)
        for t in todo:
            results.append(make_scene(t))
            bar.update(t[1])
    else:
        ctx = mp.get_context("spawn")  # fresh GL state per worker; fork would share the EGL display
        with ctx.Pool(min(job.workers, len(todo)), initializer=_init_worker, initargs=(job,)) as workers:
            for r in workers.imap_unordered(make_scene, todo):
                results.append(r)
                bar.update(r["frames"])
    bar.close()
    seconds = time.perf_counter() - t0
    made = sum(r["frames"] for r in results)
    visib = [v for r in results for v in r["visib"]]
    return {
        "images": sum(n for _, n in tasks), "made": made, "skipped": skipped, "scenes": len(tasks),
        "objects": [o.name for o in objects], "mean_visib_fract": float(np.mean(visib)) if visib else None,
        "seconds": round(seconds, 2), "images_per_s": round(made / seconds, 2) if made else None,
        "out": str(job.out), "sequences": [r for r in results if job.mode == "sequence"],
    }
