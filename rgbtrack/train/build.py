"""A training run from a composed ``train`` config: the task, its cache, the validation frames, the Trainer.

``python -m rgbtrack.train`` is a thin entry over ``run``; scripts and tests build tasks with
``task_from_config`` (e.g. from a bundle's recorded config).
"""

from __future__ import annotations

import functools
import logging
import time
from pathlib import Path

import numpy as np
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf

from rgbtrack.config import build, plain, value
from rgbtrack.data.layouts import read_gen_manifest, train_cache_dir
from rgbtrack.data.objects import load_dataset_objects
from rgbtrack.errors import ConfigError
from rgbtrack.models.bundle import LEGACY_NET, BundleError, load_bundle, weights_digest
from rgbtrack.render import check_backend
from rgbtrack.train.augment import AugmentSpec
from rgbtrack.train.loop import Hardware, LoopSettings, Trainer, TrainError, init_distributed
from rgbtrack.train.losses import LOSS_NORMS
from rgbtrack.train.samples import (
    CacheGenerations,
    CacheSpec,
    HypothesisSpec,
    build_cache,
    cache_nbytes,
    cache_renderer,
    check_data_dir,
    list_instances,
    load_cache,
    split_scenes,
)
from rgbtrack.train.segmentation import (
    OccluderSpec,
    PriorSpec,
    SegCacheSpec,
    SegmenterTask,
    build_seg_cache,
    load_seg_cache,
)
from rgbtrack.train.tasks import RefinerTask, ScorerTask, load_val_frames

log = logging.getLogger("rgbtrack.train")

REFINER_HEADS = ("regression", "flow")
# Options that measured worse and were removed, with the value that every run since trains with: a recorded
# config that sets them otherwise is refused when training and accepted when validating an older bundle.
REMOVED_OPTIONS = {"validity": False, "fusion": "late", "loss.kind": "residual"}

# Keys of configs recorded by bundles of older versions, and what they mean now.
_LEGACY_HYPOTHESES = {"trans_scale_random": lambda v: ("trans_scale_p", 1.0 if v else 0.0)}


def hypotheses_from_config(node) -> HypothesisSpec:
    """``model.hypotheses`` as a HypothesisSpec (also the configs recorded by older bundles)."""
    hyp = dict(plain(node))
    for old, new in _LEGACY_HYPOTHESES.items():
        if old in hyp:
            k, v = new(hyp.pop(old))
            hyp[k] = v
    return build(HypothesisSpec, hyp, where="model.hypotheses")


def task_from_config(cfg: DictConfig, objects=None, refiner=None):
    """The task (refiner or scorer), its network arguments and its hypothesis spec.

    objects (an ObjectSet): the training objects (None: an evaluation that only validates, which accepts the
    configs of bundles trained with options since removed). refiner: the ModelEntry that refines a scorer's
    grid hypotheses (``hypothesis_refiner``; evaluations pass the bundle's own)."""
    m = cfg.model
    hyp = hypotheses_from_config(m.hypotheses)
    inputs = {"crop_size": value(cfg.size, "crop_size", int), "crop_ratio": value(m, "crop_ratio", float),
              "depth_input": value(m, "depth_input", bool), "min_depth": value(m, "min_depth", float)}
    if objects is not None:  # training, not validation
        for key, default in REMOVED_OPTIONS.items():
            got = OmegaConf.select(m, key, default=default)
            if got != default:
                raise ConfigError(f"model.{key}={got}: removed, it measured worse "
                                  "(docs/training.md#measured-choices); leave the key out")
    # A config recorded by an older bundle may lack positions: its network was built with LEGACY_NET's.
    net = {"width": value(cfg.size, "width", float), "heads": value(m, "heads", int),
           "positions": str(m.get("positions", LEGACY_NET["positions"]))}
    if m.kind == "refiner":
        inputs.update(rot_rep=m.rot_rep, rot_normalizer=float(np.deg2rad(value(m, "rot_normalizer_deg", float))),
                      trans_rep=m.trans_rep)
        head = str(m.get("head", "regression"))  # an older bundle's config has none: regression
        if head not in REFINER_HEADS:
            raise ConfigError(f"model.head must be one of {list(REFINER_HEADS)}, got {head!r}")
        if head == "flow":  # recorded only for flow, so that regression runs and older bundles resume as they were
            net = {"head": "flow", **{k: v for k, v in net.items() if k != "heads"},
                   "corr_radius": value(m, "corr_radius", int)}
        else:
            net["rot_rep"] = m.rot_rep
        norm = str(m.loss.get("norm", "l2"))
        if norm not in LOSS_NORMS:
            raise ConfigError(f"model.loss.norm must be one of {list(LOSS_NORMS)}, got {norm!r}")
        task = RefinerTask(inputs, value(m.loss, "w_trans", float), value(m.loss, "w_rot", float), hyp,
                           value(m, "val_iterations", int), norm)
    elif m.kind == "scorer":
        task = ScorerTask(inputs, value(m, "margin", float), hyp, refiner)
    else:
        raise ConfigError(f"model.kind: unknown model kind {m.kind!r} (use model=refiner, model=scorer or "
                          "model=segmenter)")
    return task, net, hyp


def hypothesis_refiner(cfg: DictConfig, hyp: HypothesisSpec):
    """The refiner entry (``load_bundle``) that refines the scorer's grid hypotheses: ``model.refiner``, a bundle
    or run folder; None for other sources. A one-line error when it is needed and missing."""
    if hyp.source == "random":
        return None
    path = cfg.model.get("refiner")
    if not path:
        raise ConfigError(f"model.hypotheses.source={hyp.source} needs model.refiner=BUNDLE_OR_RUNDIR (a trained "
                          "refiner)")
    try:
        return load_bundle(path, require=("refiner",))["refiner"]
    except BundleError as e:
        raise ConfigError(f"model.refiner: {e}") from None


def cache_spec(cfg: DictConfig, task, hyp: HypothesisSpec, scene_ids: list[int], objects,
               refiner=None) -> CacheSpec:
    """What the training cache of this config holds (the renderer and the meshes too: another backend, or the
    BOP models' vertex colours where the textured originals moved, draw other crops)."""
    obj_ids = None if cfg.obj_ids is None else tuple(int(i) for i in cfg.obj_ids)
    per_instance = cfg.cache.per_instance if cfg.cache.per_instance is not None else cfg.model.per_instance
    args = plain(cfg.renderer.args) or {}
    return CacheSpec(scene_ids=tuple(scene_ids), obj_ids=obj_ids, min_visib=value(cfg.cache, "min_visib", float),
                     per_instance=int(per_instance), crop_size=task.inputs["crop_size"],
                     crop_ratio=task.inputs["crop_ratio"], hypotheses=hyp, seed=value(cfg, "seed", int),
                     renderer=str(cfg.renderer.backend),
                     renderer_args=tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in sorted(args.items())),
                     with_depth=task.inputs["depth_input"], meshes=objects.fingerprint(),
                     refiner=weights_digest(refiner.state_dict) if refiner is not None else "")


def pair_setup(cfg: DictConfig, ds, objects, refiner=None):
    """What a refiner or scorer run (and the scripts that time or probe one) trains on: its task, network
    arguments and hypothesis spec, the training and validation scenes, and the training cache's spec."""
    task, net, hyp = task_from_config(cfg, objects, refiner)
    train_scenes, val_scenes = split_scenes(ds.scene_ids(), value(cfg.cache, "val_fraction", float))
    return task, net, hyp, train_scenes, val_scenes, cache_spec(cfg, task, hyp, train_scenes, objects, refiner)


def provenance(cfg: DictConfig, data: Path, cache_dir: Path, cache_items: int, train_scenes: list[int],
               val_scenes: list[int], objects) -> dict:
    """What a training run records in its bundle: the data (with gen_data's manifest, so evaluations can
    tell whether their data shares the training data's seed pool: rgbtrack.eval.heldout), the cache, the
    objects' sizes and the config."""
    return {"data": str(data.resolve()), "data_manifest": read_gen_manifest(data), "cache": cache_dir.name,
            "cache_items": int(cache_items), "train_scenes": len(train_scenes), "val_scenes": len(val_scenes),
            # Inference refuses meshes far from these sizes (wrong units or a bundle for other objects).
            "objects": {objects[i].name: float(objects[i].diameter) for i in objects},
            "config": OmegaConf.to_container(cfg, resolve=True)}


def segmenter_task(cfg: DictConfig, objects) -> tuple[SegmenterTask, dict]:
    """The segmenter's task and network arguments: one output channel per object of ``cfg.obj_ids`` (default
    every object of the data), in obj_id order."""
    m = cfg.model
    ids = sorted(objects) if cfg.obj_ids is None else sorted(int(i) for i in cfg.obj_ids)
    missing = [i for i in ids if i not in objects]
    if missing:
        raise ConfigError(f"obj_ids: {missing} are not objects of the data (it has {sorted(objects)})")
    hw = [int(x) for x in plain(m.input_hw)]
    if len(hw) != 2 or min(hw) < 32 or hw[0] % 32 or hw[1] % 32:
        raise ConfigError(f"model.input_hw: (h, w), multiples of 32, got {plain(m.input_hw)}")
    inputs = {"input_hw": hw, "crop_scale": value(m, "crop_scale", float), "obj_ids": ids,
              "names": [objects[i].name for i in ids],
              "diameters": [float(objects[i].diameter) for i in ids], "threshold": value(m, "threshold", float)}
    task = SegmenterTask(inputs, build(PriorSpec, m.prior, where="model.prior"),
                         build(OccluderSpec, m.occluders, where="model.occluders"), value(m, "w_iou", float),
                         plain(m.augment_overrides))
    return task, {"n_objects": len(ids), "widths": [int(w) for w in m.widths]}


def run_segmenter(cfg: DictConfig, hw: Hardware, loop: LoopSettings, augment: AugmentSpec, data: Path, ds,
                  objects) -> dict:
    """The segmenter's run: its frame caches (training and validation scenes), then the loop."""
    if value(cfg.cache, "refresh_every", int):
        raise ConfigError("cache.refresh_every: the segmenter's frames are not re-drawn (leave it 0)")
    task, net = segmenter_task(cfg, objects)
    train_scenes, val_scenes = split_scenes(ds.scene_ids(), value(cfg.cache, "val_fraction", float))
    lead = not dist.is_initialized() or dist.get_rank() == 0
    t0 = time.perf_counter()
    specs = [SegCacheSpec(tuple(s), tuple(task.inputs["obj_ids"]), tuple(task.inputs["input_hw"]))
             for s in (train_scenes, val_scenes)]
    if lead:
        for spec in specs:
            build_seg_cache(data, spec, progress=bool(cfg.progress))
    if dist.is_initialized():
        dist.barrier()
    cache_dir = train_cache_dir(data, specs[0].key())
    cache = load_seg_cache(cache_dir)
    cache_s = time.perf_counter() - t0
    val = None
    if lead:
        val_cache = load_seg_cache(train_cache_dir(data, specs[1].key()))
        frames = task.val_frames(val_cache, value(cfg.model, "val_frames", int), value(cfg, "seed", int))
        val = (frames, lambda: None)
        log.info("segmenter cache %s: %d frames, %.2f GB, ready in %.1f s; %d validation frames", specs[0].key(),
                 len(cache["rgb"]), cache_nbytes(cache) / 1e9, cache_s, len(frames))
    prov = provenance(cfg, data, cache_dir, len(cache["rgb"]), train_scenes, val_scenes, objects)
    trainer = Trainer(task, net, cache, Path(cfg.out), loop, hw, augment, value(cfg, "seed", int), val=val,
                      provenance=prov, progress=bool(cfg.progress), init=cfg.get("init"))
    t1 = time.perf_counter()
    result = trainer.fit()
    result.update(train_seconds=round(time.perf_counter() - t1, 1), cache_seconds=round(cache_s, 1),
                  samples_seen=trainer.step * loop.batch_size * trainer.world)
    return result


def run(cfg: DictConfig) -> dict:
    """Build the cache, the validation frames and the trainer from a composed train config, and train."""
    hw = init_distributed(Hardware.from_config(cfg.trainer))
    loop = LoopSettings.from_config(cfg.train)
    if loop.max_steps <= 0 or loop.batch_size <= 0:
        raise TrainError(f"train.max_steps and train.batch_size must be > 0, got {loop.max_steps}, {loop.batch_size}")
    augment = build(AugmentSpec, cfg.augment, where="augment")
    check_backend(str(cfg.renderer.backend))
    data = Path(cfg.data)
    ds = check_data_dir(data)
    objects = load_dataset_objects(data)
    if cfg.model.kind == "segmenter":
        return run_segmenter(cfg, hw, loop, augment, data, ds, objects)
    hyp_refiner = hypothesis_refiner(cfg, hypotheses_from_config(cfg.model.hypotheses))
    task, net, hyp, train_scenes, val_scenes, spec = pair_setup(cfg, ds, objects, hyp_refiner)
    lead = not dist.is_initialized() or dist.get_rank() == 0
    t0 = time.perf_counter()
    cache_dir = train_cache_dir(data, spec.key())
    if lead:
        build_cache(data, spec, progress=bool(cfg.progress), refiner=hyp_refiner)
    if dist.is_initialized():
        dist.barrier()  # the other processes read the cache the first one renders
    refresh = value(cfg.cache, "refresh_every", int)
    generations = CacheGenerations(data, spec, refresh, bool(cfg.progress), hyp_refiner) if refresh else None
    cache = load_cache(cache_dir) if generations is None else generations.at(0)
    cache_s = time.perf_counter() - t0
    n_items, nbytes = len(cache["rgb_A"]), cache_nbytes(cache)
    source = generations or cache
    del cache  # a later generation replaces it in memory
    make = functools.partial(cache_renderer, spec, objects)  # for validation

    val = None
    if lead:
        val_inst = list_instances(ds, val_scenes, None if spec.obj_ids is None else list(spec.obj_ids),
                                  spec.min_visib)
        frames = load_val_frames(ds, val_inst, objects, value(cfg.cache, "val_instances", int))
        val = (frames, make) if frames else None
        log.info("cache %s: %d items, %.2f GB, ready in %.1f s%s; %d validation instances", cache_dir.name,
                 n_items, nbytes / 1e9, cache_s, f", a fresh one every {refresh} steps" if refresh else "",
                 len(frames))
    prov = provenance(cfg, data, cache_dir, n_items, train_scenes, val_scenes, objects)
    trainer = Trainer(task, net, source, Path(cfg.out), loop, hw, augment, value(cfg, "seed", int), val=val,
                      provenance=prov, progress=bool(cfg.progress), init=cfg.get("init"))
    t1 = time.perf_counter()
    result = trainer.fit()
    result["train_seconds"] = round(time.perf_counter() - t1, 1)
    result["cache_seconds"] = round(cache_s, 1)
    result["samples_seen"] = trainer.step * loop.batch_size * trainer.world
    return result
