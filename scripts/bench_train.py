"""Time of a full training step against a raw forward+backward+optimiser step of the same network.

The full step draws its rows from the pre-rendered crop cache, augments the observed crops and builds the
network inputs; the raw step reuses one batch already in memory. Both run in this process, one after the
other, after a warm-up. For comparison it also times steps whose crops are rendered live (frames read,
hypotheses drawn, crops rendered and warped: the work a loader worker would do, on the same two cores).
It also reports the renders per second and, for ``cache.refresh_every`` (fresh pairs), the step time with
the refresh's rendering spread over its steps, and the distinct pairs a run of ``train.max_steps`` sees.
The last line is ``ratio X`` (cached step / raw step; goal <= 1.15: data preparation hidden).

    python scripts/bench_train.py data=data/box [model=scorer] [steps=30] [any train override]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from rgbtrack.cli import compose, split_keys
from rgbtrack.config import build, value
from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import CACHE_PATHS
from rgbtrack.data.objects import load_dataset_objects
from rgbtrack.train.augment import AugmentSpec
from rgbtrack.train.build import pair_setup
from rgbtrack.train.loop import Hardware, LoopSettings, Trainer, init_distributed, pairs_seen
from rgbtrack.train.samples import (
    CacheSpec,
    build_cache,
    cache_nbytes,
    cache_renderer,
    check_data_dir,
    list_instances,
    load_cache,
    render_item,
)
from rgbtrack.train.tasks import make_batch


def _live_step_seconds(trainer: Trainer, data: Path, spec: CacheSpec, steps: int) -> tuple[float, float]:
    """Seconds a step takes when its crop pairs are rendered from the frames instead of read from the cache,
    and the items rendered per second (frame read, hypotheses, crops: what a cache refresh pays per item)."""
    ds = BopDataset(data)
    instances = list_instances(ds, list(spec.scene_ids), None if spec.obj_ids is None else list(spec.obj_ids),
                               spec.min_visib)
    objects = load_dataset_objects(data)
    renderer = cache_renderer(spec, objects)  # as build_cache makes it
    rng = np.random.default_rng(0)
    n = trainer.items_per_step
    t0 = time.perf_counter()
    render_s = 0.0
    for _ in range(steps):
        items = []
        t_render = time.perf_counter()
        for k in rng.choice(len(instances), n, replace=len(instances) < n):
            inst = instances[k]
            frame = ds.read_frame(inst.scene_id, inst.im_id)
            items.append(render_item(renderer, objects, frame, inst, spec, rng))
        render_s += time.perf_counter() - t_render
        rows = {key: np.stack([it[key] for it in items]) for key in items[0] if items[0][key] is not None}
        batch = make_batch(rows, np.arange(n), trainer.task.inputs, trainer.augment, torch.Generator(),
                           trainer.device)
        trainer.optimize(batch)
    return (time.perf_counter() - t0) / steps, steps * n / render_s


def main(argv: list[str]) -> None:
    args, overrides = split_keys(argv, {"steps": "30"})
    steps = int(args["steps"])
    cfg = compose("train", overrides)
    data = Path(cfg.data)
    objects = load_dataset_objects(data)
    task, net, _, _, _, spec = pair_setup(cfg, check_data_dir(data), objects)
    cache_dir = build_cache(data, spec, progress=False)
    meta = json.loads((cache_dir / CACHE_PATHS["meta"]).read_text())
    t0 = time.perf_counter()
    cache = load_cache(cache_dir)
    load_s = time.perf_counter() - t0
    hw = init_distributed(Hardware.from_config(cfg.trainer, distributed=False))
    loop_steps = value(cfg.train, "max_steps", int)
    loop = LoopSettings.from_config(cfg.train, max_steps=10**6)
    augment = build(AugmentSpec, cfg.augment, where="augment")
    trainer = Trainer(task, net, cache, Path("unused"), loop, hw, augment, value(cfg, "seed", int), progress=False)

    for _ in range(5):  # warm-up: allocator, autotuning, first-touch of the cache pages
        trainer.train_step()
    t0 = time.perf_counter()
    for _ in range(steps):
        trainer.train_step()
    full = (time.perf_counter() - t0) / steps

    live, renders_per_s = _live_step_seconds(trainer, data, spec, steps)

    batch = trainer.batch_at(trainer.step)
    for _ in range(5):
        trainer.optimize(batch)
    t0 = time.perf_counter()
    for _ in range(steps):
        trainer.optimize(batch)
    raw = (time.perf_counter() - t0) / steps

    print(f"cache: {meta['items']} items, {cache_nbytes(cache) / 1e9:.2f} GB in RAM, built in "
          f"{meta.get('build_seconds', float('nan'))} s, loaded in {load_s:.1f} s")
    print(f"{task.kind}, batch {loop.batch_size}, {hw.precision} on {hw.device} ({hw.threads} threads): "
          f"full step {full * 1000:.1f} ms ({loop.batch_size / full:.1f} samples/s), "
          f"raw forward+backward+step {raw * 1000:.1f} ms")
    print(f"live rendering instead of the cache: {live * 1000:.1f} ms a step, ratio {live / raw:.3f}; "
          f"{renders_per_s:.1f} items rendered a second")
    refresh = value(cfg.cache, "refresh_every", int)
    n_items, per_step = task.n_items(cache), trainer.items_per_step
    for every in sorted({0, refresh}):
        seen = pairs_seen(n_items, per_step, value(cfg, "seed", int), loop_steps, 1, every)
        step = full + (n_items / renders_per_s / every if every else 0.0)
        print(f"cache.refresh_every={every}: {step * 1000:.1f} ms a step with the refresh's renders spread over "
              f"it (ratio {step / raw:.3f}); {loop_steps} steps see {seen['distinct_pairs_seen']} distinct pairs, "
              f"each {seen['uses_per_pair']:.2f} times")
    print(f"ratio {full / raw:.3f}")


if __name__ == "__main__":
    main(sys.argv[1:])
