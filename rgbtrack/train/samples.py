"""Training samples from a gen_data BOP folder: object instances, pose hypotheses and the pre-rendered crop cache.

On two cores there is no spare core to render while the network trains, so the crop pairs are rendered
into a cache (chunks written atomically, an interrupted build resumes) and training only reads them and
augments the observed crops. ``CacheGenerations`` renders a fresh cache (the same instances at new
hypotheses) every few hundred steps, so that a pair is seen about once instead of many times.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from rgbtrack.config import conf_defaults
from rgbtrack.data.bop import BopDataset, BopFormatError
from rgbtrack.data.io import write_bytes_atomic, write_json_atomic
from rgbtrack.data.layouts import CACHE_PATHS, template_bank_file, train_cache_dir
from rgbtrack.data.objects import ObjectSet, load_dataset_objects
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.camera import poses_on_ray
from rgbtrack.geometry.crop import box_3d, crop_window, warp_to_crop
from rgbtrack.geometry.masks import box_centre, mask_box
from rgbtrack.geometry.rotations import rotation_grid
from rgbtrack.models.bundle import weights_digest
from rgbtrack.models.crops import crop_pairs
from rgbtrack.models.predictors import CropTarget, PoseRefiner
from rgbtrack.render.templates import ContourModel, bank_key, match_silhouette, template_bank
from rgbtrack.train.perturb import (
    closest_symmetric,
    perturb_poses,
    perturb_poses_gaussian,
    random_rotations,
    symmetric_rotation_error,
)

# 2: targets in the centred mesh frame, symmetries in metres, the renderer in the key
# 3: mask_B, the observed instance's visible mask in each crop (background swap at training time)
# 4: scorer groups from the refined grid (HypothesisSpec.source), labels that may count translation
CACHE_VERSION = 4
_REGISTER = conf_defaults("track.yaml", "register")  # the template bank registration matches
_BANKS: dict[str, ContourModel] = {}  # bank_key -> the banks this process has read


class TrainDataError(RgbtrackError):
    """The training data folder is missing, empty or inconsistent."""


@dataclass(frozen=True)
class Instance:
    """One visible object instance of one BOP frame."""

    scene_id: int
    im_id: int
    gt_id: int
    obj_id: int


DISTRIBUTIONS = ("uniform", "gaussian")
SOURCES = ("random", "grid", "templates")


@dataclass(frozen=True)
class HypothesisSpec:
    """How the hypotheses of one training item are drawn around the ground truth (metres, degrees).

    group_size 1 is a refiner item: one perturbed pose. ``distribution`` "gaussian" is MegaPose's: Gaussian
    translation offsets of std trans_std per axis and Euler angles of std rot_std_deg each; validation
    draws its start poses the same way. "uniform" (the earlier recipe) perturbs by up to trans_max and
    rot_max_deg; with probability trans_scale_p the translation bound is first scaled by u ~ U(0, 1), so
    that many pairs are nearly aligned. A scorer
    item is a group. With ``source`` "random": n_pos positives within pos_rot_max_deg (< positive_deg),
    n_near negatives between positive_deg * 1.5 and near_rot_max_deg, the rest at any rotation beyond
    that; all share the translation noise trans_max, so rotation is what tells them apart. With "grid"
    (the groups registration scores, ``grid_hypotheses``): grid rotations at the mask centre at a trial
    depth (the truth's times exp(N(0, depth_std))), refined refine_iterations times by a trained refiner.
    With "templates" (what the default registration ranks, ``template_hypotheses``): the template
    matcher's best candidates on the visible mask, each at its own depth, and n_depth depth negatives,
    refined the same way.
    A hypothesis is positive within positive_deg (symmetry-aware) and, where pos_trans_frac is set,
    within pos_trans_frac x the object's diameter of the true translation.

    Every value comes from the model's YAML (``model.hypotheses`` of conf/model/refiner.yaml or scorer.yaml,
    built with ``rgbtrack.config.build``); a field left None does not apply to that kind of item.
    """

    group_size: int
    trans_max: tuple[float, float, float] | None = None
    rot_max_deg: float | None = None
    trans_scale_p: float | None = None
    distribution: str = "uniform"
    trans_std: tuple[float, float, float] | None = None
    rot_std_deg: float | None = None
    n_pos: int | None = None
    n_near: int | None = None
    pos_rot_max_deg: float | None = None
    near_rot_max_deg: float | None = None
    positive_deg: float | None = None
    source: str = "random"
    depth_std: float | None = None
    refine_iterations: int | None = None
    pos_trans_frac: float | None = None
    n_depth: int | None = None

    def __post_init__(self):
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(f"distribution must be one of {list(DISTRIBUTIONS)}, got {self.distribution!r}")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {list(SOURCES)}, got {self.source!r}")
        if self.source != "random" and self.group_size == 1:
            raise ValueError(f"source {self.source} makes scorer groups: group_size must be > 1")
        if self.source == "grid":
            need = ("n_pos", "n_near", "positive_deg", "depth_std", "refine_iterations")
        elif self.source == "templates":
            need = ("n_depth", "positive_deg", "depth_std", "refine_iterations")
        elif self.group_size != 1:
            need = ("trans_max", "n_pos", "n_near", "pos_rot_max_deg", "near_rot_max_deg", "positive_deg")
        elif self.distribution == "gaussian":
            need = ("trans_std", "rot_std_deg")
        else:
            need = ("trans_max", "rot_max_deg", "trans_scale_p")
        missing = [k for k in need if getattr(self, k) is None]
        if missing:
            kind = "refiner items (group_size 1)" if self.group_size == 1 else "scorer groups"
            raise ValueError(f"{', '.join(missing)}: needed by {kind}")


def sample_hypotheses(T_gt: np.ndarray, rng: np.random.Generator, spec: HypothesisSpec) -> np.ndarray:
    """(group_size, 4, 4) hypotheses around the ground truth T_gt (4, 4), in random order for groups."""
    if spec.group_size == 1 and spec.distribution == "gaussian":
        return perturb_poses_gaussian(T_gt[None], rng, spec.trans_std, np.deg2rad(spec.rot_std_deg))
    if spec.group_size == 1:
        scale = rng.uniform() if rng.uniform() < spec.trans_scale_p else 1.0
        return perturb_poses(T_gt[None], rng, np.asarray(spec.trans_max) * scale, np.deg2rad(spec.rot_max_deg))
    n_far = spec.group_size - spec.n_pos - spec.n_near
    if n_far < 0:
        raise ValueError(f"group_size {spec.group_size} < n_pos + n_near = {spec.n_pos + spec.n_near}")
    lo = np.deg2rad(spec.positive_deg * 1.5)
    R = np.concatenate([
        random_rotations(spec.n_pos, rng, np.deg2rad(spec.pos_rot_max_deg)),
        random_rotations(spec.n_near, rng, np.deg2rad(spec.near_rot_max_deg), lo),
        random_rotations(n_far, rng, np.pi, np.deg2rad(spec.near_rot_max_deg)),
    ])
    T = np.repeat(T_gt[None].astype(np.float64), spec.group_size, axis=0)
    T[:, :3, :3] = R @ T[:, :3, :3]
    T[:, :3, 3] += rng.uniform(-1.0, 1.0, size=(spec.group_size, 3)) * np.asarray(spec.trans_max)
    return T[rng.permutation(spec.group_size)]


def grid_hypotheses(T_gt: np.ndarray, symmetries: np.ndarray, mask: np.ndarray, K: np.ndarray,
                    rng: np.random.Generator, spec: HypothesisSpec, refine) -> np.ndarray:
    """(group_size, 4, 4) hypotheses as registration makes them, in random order.

    Grid rotations (``rotation_grid``) at the centre of the visible mask (H, W) back-projected at a trial
    depth, the truth's T_gt (4, 4) z times exp(N(0, depth_std)); then ``refine`` ((N, 4, 4) -> (N, 4, 4),
    the trained refiner's refine_iterations steps). The n_pos + n_near grid rotations nearest the truth
    (symmetry-aware; after refinement the positives and the hard negatives) are always in the group, the
    rest are drawn from the others.
    """
    R = rotation_grid()
    n_near = spec.n_pos + spec.n_near
    if not 0 < n_near <= spec.group_size <= len(R):
        raise ValueError(f"grid groups need 0 < n_pos + n_near <= group_size <= {len(R)}")
    order = np.argsort(symmetric_rotation_error(R, T_gt[:3, :3], symmetries))
    pick = np.concatenate([order[:n_near], rng.choice(order[n_near:], spec.group_size - n_near, replace=False)])
    box = mask_box(mask)
    if box is None:
        raise ValueError("grid hypotheses need a non-empty visible mask")
    uv = box_centre(box)
    z = T_gt[2, 3] * np.exp(rng.normal(0.0, spec.depth_std))
    T = refine(poses_on_ray(R[pick], uv, z, K))
    return T[rng.permutation(spec.group_size)]


def template_hypotheses(T_gt: np.ndarray, symmetries: np.ndarray, mask: np.ndarray, K: np.ndarray,
                        rng: np.random.Generator, spec: HypothesisSpec, refine, bank: ContourModel) -> np.ndarray:
    """(group_size, 4, 4) hypotheses as the default registration makes them, in random order.

    The template matcher's (``match_silhouette``) best group_size - n_depth candidates on the visible mask
    (H, W), each at the depth its silhouette implies, and n_depth depth negatives: the candidate nearest
    the truth T_gt (4, 4) (symmetry-aware), slid along its ray to its depth times exp(+-U(2, 4) depth_std);
    then ``refine`` ((N, 4, 4) -> (N, 4, 4)) as registration refines them.
    """
    n = spec.group_size - spec.n_depth
    if n < 1:
        raise ValueError(f"template groups need group_size > n_depth, got {spec.group_size}, {spec.n_depth}")
    T = match_silhouette(bank, mask, K, top=n, sym_R=symmetries[:, :3, :3]).T_cam_obj
    if len(T) < n:  # a silhouette with fewer distinct look-alikes: the best again, jittered in depth below
        T = np.concatenate([T, np.repeat(T[:1], n - len(T), 0)])
    near = T[int(np.argmin(symmetric_rotation_error(T[:, :3, :3], T_gt[:3, :3], symmetries)))]
    f = np.exp(rng.choice([-1.0, 1.0], spec.n_depth) * rng.uniform(2, 4, spec.n_depth) * spec.depth_std)
    wrong = np.repeat(near[None], spec.n_depth, 0)
    wrong[:, :3, 3] *= f[:, None]
    T = refine(np.concatenate([T, wrong]))
    return T[rng.permutation(spec.group_size)]


def registration_hypotheses(spec: HypothesisSpec, T_gt: np.ndarray, symmetries: np.ndarray, mask: np.ndarray,
                            K: np.ndarray, rng: np.random.Generator, refine, renderer, mesh_id: int, mesh,
                            radius: float) -> np.ndarray:
    """A group as registration makes it, by ``spec.source``: ``grid_hypotheses`` or ``template_hypotheses``
    (with registration's own template bank of the renderer's mesh ``mesh_id``, as conf/track.yaml's
    register node sets it)."""
    if spec.source == "grid":
        return grid_hypotheses(T_gt, symmetries, mask, K, rng, spec, refine)
    views, points = _REGISTER["bank_views"], _REGISTER["bank_points"]
    key = bank_key(mesh.vertices, mesh.faces, views, points)
    if key not in _BANKS:  # read once per mesh and process, not once per training item
        _BANKS[key] = template_bank(renderer, mesh_id, mesh, radius, views, points, template_bank_file(key))
    return template_hypotheses(T_gt, symmetries, mask, K, rng, spec, refine, _BANKS[key])


def positives(T_hyp: np.ndarray, T_gt: np.ndarray, symmetries: np.ndarray, diameter: float,
              spec: HypothesisSpec) -> np.ndarray:
    """(L,) bool: which hypotheses T_hyp (L, 4, 4) a scorer should rank first (spec's positive_deg and
    pos_trans_frac); all False for refiner items."""
    rot_err = symmetric_rotation_error(T_hyp[:, :3, :3], T_gt[:3, :3], symmetries)
    ok = rot_err < np.deg2rad(spec.positive_deg or 0.0)
    if spec.pos_trans_frac is not None:
        ok &= np.linalg.norm(T_hyp[:, :3, 3] - T_gt[:3, 3], axis=1) < spec.pos_trans_frac * diameter
    return ok


# ---- the data folder ---------------------------------------------------------------------------------------


def list_instances(ds: BopDataset, scene_ids: list[int], obj_ids: list[int] | None, min_visib: float) -> list[Instance]:
    """Instances of the wanted objects (None: all) that are at least min_visib visible."""
    out = []
    for s in scene_ids:
        for im in ds.im_ids(s):
            for g, (gt, info) in enumerate(zip(ds.gt(s, im), ds.gt_info(s, im), strict=True)):
                if (obj_ids is None or gt.obj_id in obj_ids) and info.visib_fract >= min_visib:
                    out.append(Instance(s, im, g, gt.obj_id))
    return out


def split_scenes(scene_ids: list[int], val_fraction: float) -> tuple[list[int], list[int]]:
    """(train, val) scene ids: the last ceil(val_fraction * n) scenes (at least one) are held out."""
    if len(scene_ids) < 2:
        raise TrainDataError(f"need at least 2 scenes to hold one out for validation, have {len(scene_ids)}")
    n_val = min(len(scene_ids) - 1, max(1, int(np.ceil(val_fraction * len(scene_ids)))))
    return scene_ids[:-n_val], scene_ids[-n_val:]


# ---- the pre-rendered cache ----------------------------------------------------------------------------------

FIELDS = ("rgb_A", "depth_A", "rgb_B", "mask_B", "depth_B", "K_crop", "T_hyp", "T_gt", "radius", "obj_id", "label",
          "ids")


@dataclass(frozen=True)
class CacheSpec:
    """Everything that decides the cache's content (its hash names the cache folder)."""

    scene_ids: tuple[int, ...]
    obj_ids: tuple[int, ...] | None
    min_visib: float
    per_instance: int
    crop_size: int
    crop_ratio: float
    hypotheses: HypothesisSpec
    seed: int
    renderer: str
    renderer_args: tuple = ()
    with_depth: bool = False
    chunk_instances: int = 256
    meshes: str = ""  # ObjectSet.fingerprint() of the meshes the crops are rendered from
    refiner: str = ""  # weights_digest of the refiner that refines registration's hypotheses (source grid, templates)
    generation: int = 0  # CacheGenerations' index: the same instances at newly drawn hypotheses

    def key(self) -> str:
        d = asdict(self)
        if not d["generation"]:  # generation 0 keeps the key it had before generations existed
            del d["generation"]
        blob = json.dumps({"v": CACHE_VERSION, **d}, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def chunk_seed(self, chunk: int) -> list[int]:
        return [self.seed, chunk] + ([self.generation] if self.generation else [])


def crop_mask(mask: np.ndarray, K: np.ndarray, T_cam_obj: np.ndarray, radius: float, crop_ratio: float,
              size: int) -> np.ndarray:
    """(H, W) bool image mask -> (N, size, size) bool, cut by the windows ``crop_pairs`` cuts rgb_B by (nearest)."""
    T_cam_obj = np.asarray(T_cam_obj, np.float64).reshape(-1, 4, 4)
    n = len(T_cam_obj)
    K = np.asarray(K, np.float64)
    A = crop_window(box_3d(np.broadcast_to(K, (n, 3, 3)), T_cam_obj[:, :3, 3], radius * crop_ratio), (size, size))
    m = torch.as_tensor(np.ascontiguousarray(mask, np.uint8))[None, None]
    return warp_to_crop(m, torch.as_tensor(A, dtype=torch.float32), (size, size), mode="nearest")[:, 0].numpy() > 0


def render_item(renderer, objects: ObjectSet, frame, inst: Instance, spec: CacheSpec, rng,
                refiner: PoseRefiner | None = None) -> dict[str, np.ndarray]:
    """One training item (cache row) of an instance: hypotheses drawn, crop pairs rendered and warped.

    Poses are of the centred mesh the renderer draws (the BOP pose moved by the object's offset). mask_B
    (L, S, S) bool is the instance's visible mask cropped as rgb_B: what a background swap keeps.
    refiner: refines the hypotheses of sources "grid" and "templates" (required there)."""
    obj = objects[inst.obj_id]
    T_gt = obj.to_centred(frame.gts[inst.gt_id].T_cam_obj)
    h = spec.hypotheses
    if h.source == "random":
        T_hyp = sample_hypotheses(T_gt, rng, h)
    else:
        if refiner is None:
            raise ValueError(f"{h.source} hypotheses need a refiner")
        i = objects.index(inst.obj_id)
        target = CropTarget(frame.rgb, frame.camera.K, None, i, obj.radius, np.eye(4)[None])

        def refine(T):
            return refiner.refine([replace(target, T_cam_obj=T)], h.refine_iterations)[0]

        T_hyp = registration_hypotheses(h, T_gt, obj.symmetries, frame.masks_visib[inst.gt_id], frame.camera.K, rng,
                                        refine, renderer, i, obj.mesh, obj.radius)
    return render_item_at(renderer, objects, frame, inst, spec, T_hyp)


def render_item_at(renderer, objects: ObjectSet, frame, inst: Instance, spec: CacheSpec,
                   T_hyp: np.ndarray) -> dict[str, np.ndarray]:
    """The cache row of an instance at given hypotheses T_hyp (L, 4, 4) of the centred mesh (see render_item)."""
    obj = objects[inst.obj_id]
    T_gt = obj.to_centred(frame.gts[inst.gt_id].T_cam_obj)
    depth = frame.depth if spec.with_depth else None
    pairs = crop_pairs(renderer, objects.index(inst.obj_id), frame.rgb, depth, frame.camera.K, T_hyp, obj.radius,
                       spec.crop_ratio, spec.crop_size)
    return {
        "rgb_A": pairs.rgb_A, "depth_A": pairs.depth_A.astype(np.float16),
        "rgb_B": pairs.rgb_B,
        "mask_B": crop_mask(frame.masks_visib[inst.gt_id], frame.camera.K, T_hyp, obj.radius, spec.crop_ratio,
                            spec.crop_size),
        "depth_B": pairs.depth_B.astype(np.float16) if spec.with_depth else None,
        "K_crop": pairs.K_crop, "T_hyp": T_hyp.astype(np.float32),
        "T_gt": closest_symmetric(T_gt, T_hyp, obj.symmetries).astype(np.float32),
        "radius": np.float32(obj.radius), "obj_id": np.int32(inst.obj_id),
        "label": positives(T_hyp, T_gt, obj.symmetries, obj.diameter, spec.hypotheses),
        "ids": np.array([inst.scene_id, inst.im_id, inst.gt_id], np.int32),
    }


def cache_renderer(spec: CacheSpec, objects: ObjectSet):
    """A renderer of the cache's backend holding ``objects.meshes``: what the cache's crops and validation are
    drawn with."""
    from rgbtrack.render import make_renderer

    renderer = make_renderer(spec.renderer, **dict(spec.renderer_args))
    renderer.set_meshes(objects.meshes)
    return renderer


def build_cache(data_dir: Path, spec: CacheSpec, progress: bool = True, refiner=None) -> Path:
    """Render the cache of ``spec`` into ``train_cache_dir(data_dir, spec.key())`` (``CACHE_PATHS``:
    DATA/rgbtrack_cache/<hash>) unless it is complete; returns it.

    Each chunk of instances is one .npz written atomically and seeded by (seed, chunk), so a rerun after
    an interruption renders only the missing chunks and gives the same bytes.
    refiner: a ModelEntry (``load_bundle``) whose weights (spec.refiner) refine grid hypotheses.
    """
    out = train_cache_dir(data_dir, spec.key())
    meta_path = out / CACHE_PATHS["meta"]
    if meta_path.is_file():
        return out
    t0 = time.perf_counter()
    ds = BopDataset(data_dir)
    instances = list_instances(ds, list(spec.scene_ids), None if spec.obj_ids is None else list(spec.obj_ids),
                               spec.min_visib)
    if not instances:
        raise TrainDataError(f"{data_dir}: no instance of objects {spec.obj_ids} with visib_fract >= {spec.min_visib}")
    objects = load_dataset_objects(data_dir)
    renderer = cache_renderer(spec, objects)
    ref = None
    if spec.hypotheses.source != "random":
        if refiner is None or weights_digest(refiner.state_dict) != spec.refiner:
            raise ValueError(f"a cache of {spec.hypotheses.source} hypotheses needs the refiner its spec names")
        ref = PoseRefiner(refiner.build(), renderer, refiner.inputs)
    chunks = [instances[i : i + spec.chunk_instances] for i in range(0, len(instances), spec.chunk_instances)]
    out.mkdir(parents=True, exist_ok=True)
    todo = [c for c in range(len(chunks)) if not (out / CACHE_PATHS["chunk"].format(chunk=c)).is_file()]
    bar = tqdm(total=sum(len(chunks[c]) for c in todo), desc="cache", unit="inst", disable=not progress)
    for c in todo:
        rng = np.random.default_rng(spec.chunk_seed(c))
        items = []
        for inst in chunks[c]:
            frame = ds.read_frame(inst.scene_id, inst.im_id)
            items += [render_item(renderer, objects, frame, inst, spec, rng, ref)
                      for _ in range(spec.per_instance)]
            bar.update(1)
        arrays = {k: np.stack([it[k] for it in items]) for k in FIELDS if items[0][k] is not None}
        write_bytes_atomic(out / CACHE_PATHS["chunk"].format(chunk=c), npz_bytes(arrays))
    bar.close()
    write_json_atomic(meta_path, {"version": CACHE_VERSION, "spec": asdict(spec), "chunks": len(chunks),
                                  "items": len(instances) * spec.per_instance, "data": str(data_dir),
                                  "build_seconds": round(time.perf_counter() - t0, 1)})
    return out


class CacheGenerations:
    """The cache each training step draws from: generation ``step // refresh_every`` of ``spec`` (0: the
    first cache, for the whole run when refresh_every is 0). A generation is rendered when a step first
    needs it, by the lead process of a distributed run while the others wait, and deterministically from its
    spec, so a resumed run rebuilds the same one. Only generation 0 and the current one stay on disk.

    refiner: as ``build_cache``'s. The counters (rendered items, seconds) are what a run reports as renders
    per second beside its step time."""

    def __init__(self, data_dir: Path, spec: CacheSpec, refresh_every: int = 0, progress: bool = True,
                 refiner=None):
        if refresh_every < 0:
            raise ValueError(f"cache.refresh_every must be >= 0, got {refresh_every}")
        self.data_dir, self.spec, self.refresh_every = Path(data_dir), spec, int(refresh_every)
        self.progress, self.refiner = progress, refiner
        self.lead = not dist.is_initialized() or dist.get_rank() == 0
        self._generation, self._cache = -1, None
        self.rendered_items, self.render_seconds = 0, 0.0

    def generation(self, step: int) -> int:
        return step // self.refresh_every if self.refresh_every else 0

    def path(self, generation: int) -> Path:
        return train_cache_dir(self.data_dir, replace(self.spec, generation=generation).key())

    def at(self, step: int) -> dict[str, np.ndarray]:
        """The cache of ``step``'s generation (loaded once per generation)."""
        g = self.generation(step)
        if g != self._generation:
            self._cache = None  # one generation in memory at a time
            spec = replace(self.spec, generation=g)
            built = (self.path(g) / CACHE_PATHS["meta"]).is_file()
            t0 = time.perf_counter()
            if self.lead:
                build_cache(self.data_dir, spec, self.progress, self.refiner)
            if dist.is_initialized():
                dist.barrier()  # the other processes read the generation the lead renders
            if not built:
                self.rendered_items += int(json.loads((self.path(g) / CACHE_PATHS["meta"]).read_text())["items"])
                self.render_seconds += time.perf_counter() - t0
            self._cache = load_cache(self.path(g))
            old = self._generation
            if self.lead and old >= 1 and old != g:
                shutil.rmtree(self.path(old), ignore_errors=True)  # rebuilt from its spec if ever needed again
            self._generation = g
        return self._cache

    def stats(self) -> dict[str, float]:
        """What the run rendered while training (generations after the first cache)."""
        rate = self.rendered_items / self.render_seconds if self.render_seconds else 0.0
        return {"refresh_every": self.refresh_every, "rendered_while_training": self.rendered_items,
                "render_seconds": round(self.render_seconds, 1), "renders_per_second": round(rate, 1)}


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def load_cache(cache_dir: Path) -> dict[str, np.ndarray]:
    """All chunks of a complete cache, concatenated: {field: (N, L, ...) array} (radius, obj_id, ids: (N, ...)).

    depth_B is there only for caches built with_depth."""
    meta = json.loads((cache_dir / CACHE_PATHS["meta"]).read_text())
    parts: dict[str, list[np.ndarray]] = {k: [] for k in FIELDS}
    for c in range(meta["chunks"]):
        path = cache_dir / CACHE_PATHS["chunk"].format(chunk=c)
        try:
            with np.load(path) as z:
                for k in FIELDS:
                    if k in z.files or k != "depth_B":
                        parts[k].append(z[k])
        except (OSError, ValueError, KeyError) as e:
            raise TrainDataError(f"{path}: unreadable cache chunk ({e}); delete {cache_dir} to rebuild it") from None
    return {k: np.concatenate(v) for k, v in parts.items() if v}


def cache_nbytes(cache: dict[str, np.ndarray]) -> int:
    return sum(a.nbytes for a in cache.values())


def check_data_dir(data_dir: Path) -> BopDataset:
    """The dataset, or a one-line error when ``data_dir`` is not a gen_data BOP folder."""
    if not data_dir.is_dir():
        raise TrainDataError(f"{data_dir}: data folder not found (make one with python -m rgbtrack.gen_data)")
    ds = BopDataset(data_dir)
    try:
        if not ds.scene_ids():
            raise TrainDataError(f"{data_dir}: no scenes in train_pbr/")
        ds.models_info()
    except BopFormatError as e:
        raise TrainDataError(f"{data_dir}: not a BOP folder ({e})") from None
    return ds
