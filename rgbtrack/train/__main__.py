"""``python -m rgbtrack.train``: train the RGB-only refiner or scorer on a gen_data folder.

Examples::

    python -m rgbtrack.train model=refiner data=data/box out=runs/refiner train.max_steps=3000
    python -m rgbtrack.train model=scorer data=data/box out=runs/scorer size=full trainer=gpu
    torchrun --nproc_per_node=2 -m rgbtrack.train trainer=ddp model=refiner data=DIR out=RUNDIR

A RUNDIR that holds checkpoints/last.pt is resumed; the run ends with RUNDIR/bundle.pt.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import hydra
import numpy as np
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf

from rgbtrack.cli import CONF_DIR, fail
from rgbtrack.data.bop import BopFormatError
from rgbtrack.data.mesh import MeshError
from rgbtrack.models.bundle import BundleError
from rgbtrack.train.augment import AugmentSpec
from rgbtrack.train.loop import Hardware, LoopSettings, Trainer, TrainError, init_distributed
from rgbtrack.train.losses import LOSS_NORMS
from rgbtrack.train.samples import (
    CACHE_DIR,
    CacheSpec,
    HypothesisSpec,
    TrainDataError,
    build_cache,
    cache_nbytes,
    check_data_dir,
    list_instances,
    load_cache,
    load_dataset_objects,
    split_scenes,
)
from rgbtrack.train.tasks import RefinerTask, ScorerTask, load_val_frames

log = logging.getLogger("rgbtrack.train")


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def task_from_config(cfg: DictConfig):
    """The task (refiner or scorer), its network arguments and the cache spec minus scene ids."""
    m = cfg.model
    hyp = OmegaConf.to_container(m.hypotheses, resolve=True)
    if "trans_scale_random" in hyp:  # the configs of bundles trained before trans_scale_p
        hyp["trans_scale_p"] = 1.0 if hyp.pop("trans_scale_random") else 0.0
    hyp = HypothesisSpec(**_tuples(hyp))
    inputs = {"crop_size": int(cfg.size.crop_size), "crop_ratio": float(m.crop_ratio),
              "depth_input": bool(m.depth_input), "validity": bool(m.validity), "min_depth": float(m.min_depth)}
    net = {"width": float(cfg.size.width), "in_channels": 7 if m.validity else 6, "heads": int(m.heads),
           "positions": str(m.get("positions", "1d"))}
    if m.kind == "refiner":
        inputs.update(rot_rep=m.rot_rep, rot_normalizer=float(np.deg2rad(m.rot_normalizer_deg)),
                      trans_rep=m.trans_rep)
        net["rot_rep"] = m.rot_rep
        norm = str(m.loss.get("norm", "l2"))
        if norm not in LOSS_NORMS:
            raise TrainError(f"model.loss.norm must be one of {list(LOSS_NORMS)}, got {norm!r}")
        task = RefinerTask(inputs, float(m.loss.w_trans), float(m.loss.w_rot), hyp, int(m.val_iterations), norm)
    elif m.kind == "scorer":
        task = ScorerTask(inputs, float(m.margin), hyp)
    else:
        raise TrainError(f"unknown model kind {m.kind!r} (use model=refiner or model=scorer)")
    return task, net, hyp


def cache_spec(cfg: DictConfig, task, hyp: HypothesisSpec, scene_ids: list[int]) -> CacheSpec:
    """What the training cache of this config holds."""
    obj_ids = None if cfg.obj_ids is None else tuple(int(i) for i in cfg.obj_ids)
    return CacheSpec(scene_ids=tuple(scene_ids), obj_ids=obj_ids,
                     min_visib=float(cfg.cache.min_visib), per_instance=int(cfg.cache.per_instance or
                                                                            cfg.model.per_instance),
                     crop_size=task.inputs["crop_size"], crop_ratio=task.inputs["crop_ratio"], hypotheses=hyp,
                     seed=int(cfg.seed), with_depth=task.inputs["depth_input"])


def run(cfg: DictConfig) -> dict:
    """Build the cache, the validation frames and the trainer from a composed train config, and train."""
    hw = init_distributed(Hardware(**OmegaConf.to_container(cfg.trainer, resolve=True)))
    loop = LoopSettings(**OmegaConf.to_container(cfg.train, resolve=True))
    if loop.max_steps <= 0 or loop.batch_size <= 0:
        raise TrainError(f"train.max_steps and train.batch_size must be > 0, got {loop.max_steps}, {loop.batch_size}")
    data = Path(cfg.data)
    ds = check_data_dir(data)
    task, net, hyp = task_from_config(cfg)
    train_scenes, val_scenes = split_scenes(ds.scene_ids(), float(cfg.cache.val_fraction))
    spec = cache_spec(cfg, task, hyp, train_scenes)
    obj_ids = spec.obj_ids
    lead = not dist.is_initialized() or dist.get_rank() == 0
    t0 = time.perf_counter()
    cache_dir = data / CACHE_DIR / spec.key()
    if lead:
        build_cache(data, spec, cfg.renderer, progress=bool(cfg.progress))
    if dist.is_initialized():
        dist.barrier()  # the other processes read the cache the first one renders
    cache = load_cache(cache_dir)
    cache_s = time.perf_counter() - t0
    val = None
    objects = load_dataset_objects(data)
    if lead:
        from rgbtrack.render import make_renderer

        val_inst = list_instances(ds, val_scenes, None if obj_ids is None else list(obj_ids),
                                  float(cfg.cache.min_visib))
        frames = load_val_frames(ds, val_inst, objects, int(cfg.cache.val_instances))

        def make():
            r = make_renderer(cfg.renderer)
            r.set_meshes([objects[i].mesh for i in sorted(objects)])
            return r

        val = (frames, objects, make) if frames else None
        log.info("cache %s: %d items, %.2f GB, ready in %.1f s; %d validation instances", cache_dir.name,
                 len(cache["rgb_A"]), cache_nbytes(cache) / 1e9, cache_s, len(frames))
    prov = {"data": str(data.resolve()), "cache": cache_dir.name, "cache_items": int(len(cache["rgb_A"])),
            "train_scenes": len(train_scenes), "val_scenes": len(val_scenes),
            # Inference refuses meshes far from these sizes (wrong units or a bundle for other objects).
            "objects": {objects[i].name: float(objects[i].diameter) for i in sorted(objects)},
            "config": OmegaConf.to_container(cfg, resolve=True)}
    trainer = Trainer(task, net, cache, Path(cfg.out), loop, hw,
                      AugmentSpec(**_tuples(OmegaConf.to_container(cfg.augment, resolve=True))),
                      int(cfg.seed), val=val, provenance=prov, progress=bool(cfg.progress))
    t1 = time.perf_counter()
    result = trainer.fit()
    result["train_seconds"] = round(time.perf_counter() - t1, 1)
    result["cache_seconds"] = round(cache_s, 1)
    result["samples_seen"] = trainer.step * loop.batch_size * trainer.world
    return result


@hydra.main(config_path=CONF_DIR, config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        result = run(cfg)
        if not dist.is_initialized() or dist.get_rank() == 0:
            print(json.dumps(result, default=float))
    except (TrainError, TrainDataError, BopFormatError, MeshError, BundleError) as e:
        fail("train", e)
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


if __name__ == "__main__":
    main()
