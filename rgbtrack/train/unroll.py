"""Unrolled iterative training, cached: crop pairs at the poses the current refiner itself reaches.

Inference refines 3 times, so iterations 2 and 3 see poses the network made, not the training
distribution's draws. MegaPose trains unrolled (refine, re-render, detach, refine again). On two cores
the re-render is the cost, so the later iterations come from a pool instead: every ``refresh_every``
steps, ``refresh_items`` cache rows are refined 1..k-1 times by the current weights (rendered live from
their frames), re-cropped at the pose reached, and replace the pool's oldest pairs; each batch then
draws ``batch_share`` of its items from the pool. ``refresh_every=1`` with ``refresh_items`` = the
pool's share of a batch is live unrolling (each pair used once).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from rgbtrack.config import yaml_defaults
from rgbtrack.data.bop import BopDataset
from rgbtrack.data.objects import ObjectSet
from rgbtrack.models.predictors import CropTarget, PoseRefiner
from rgbtrack.train.samples import CacheSpec, Instance, render_item_at

_UNROLL = yaml_defaults("model/refiner.yaml", "unroll")


@dataclass(frozen=True)
class UnrollSpec:
    """``model.unroll`` of conf/model/refiner.yaml (the defaults live there).

    iterations: k; pairs after 1..k-1 steps of the current network join the batches (1: off).
    start_step: the first refresh (the network must have learnt a first step before its poses teach it).
    """

    iterations: int = _UNROLL["iterations"]
    start_step: int = _UNROLL["start_step"]
    refresh_every: int = _UNROLL["refresh_every"]
    refresh_items: int = _UNROLL["refresh_items"]
    pool_items: int = _UNROLL["pool_items"]
    batch_share: float = _UNROLL["batch_share"]

    def __post_init__(self):
        if self.iterations < 1 or self.refresh_every < 1 or self.refresh_items < 1 or self.start_step < 0:
            raise ValueError("iterations, refresh_every and refresh_items must be >= 1, start_step >= 0")
        if self.pool_items < self.refresh_items:
            raise ValueError(f"pool_items ({self.pool_items}) < refresh_items ({self.refresh_items})")
        if not 0.0 < self.batch_share < 1.0:
            raise ValueError(f"batch_share must be in (0, 1), got {self.batch_share}")

    @property
    def active(self) -> bool:
        return self.iterations > 1


class UnrollPool:
    """The pool of later-iteration pairs: cache-shaped arrays {field: (n, 1, ...)}, a ring of pool_items.

    Args:
        spec: when and how much to refresh.
        data_dir: the gen_data folder the cache was rendered from (its frames are re-cropped).
        objects: its objects; cache_spec: the cache's spec (crop size, ratio, renderer).
        make_renderer: () -> a renderer holding ``objects.meshes`` (made on first refresh).
        inputs: the refiner's input settings (task.inputs).
    """

    def __init__(self, spec: UnrollSpec, data_dir: Path, objects: ObjectSet, cache_spec: CacheSpec, make_renderer,
                 inputs: dict):
        self.spec, self.objects, self.cache_spec, self.inputs = spec, objects, cache_spec, inputs
        self.ds = BopDataset(data_dir)
        self._make_renderer, self._renderer = make_renderer, None
        self.arrays: dict[str, np.ndarray] = {}
        self.filled, self.cursor = 0, 0
        self.seconds = 0.0  # wall time spent refreshing, for the bundle's provenance

    def due(self, step: int) -> bool:
        s = self.spec
        return s.active and step >= s.start_step and (step - s.start_step) % s.refresh_every == 0

    def items_at(self, step: int, items_per_step: int) -> int:
        """How many of the items of ``step`` come from the pool (0 before its first refresh)."""
        if not self.spec.active or step < self.spec.start_step or items_per_step < 2:
            return 0
        return min(items_per_step - 1, max(1, round(items_per_step * self.spec.batch_share)))

    def provenance(self, steps: int, items_per_step: int) -> dict:
        """What the bundle records: pairs rendered from the network's own poses, and uses of each."""
        s = self.spec
        refreshes = 0 if steps <= s.start_step else (steps - 1 - s.start_step) // s.refresh_every + 1
        rendered = refreshes * s.refresh_items
        used = max(0, steps - s.start_step) * self.items_at(s.start_step, items_per_step)
        return {"unroll_refreshes": refreshes, "unroll_pairs_rendered": rendered,
                "unroll_uses_per_pair": used / max(rendered, 1), "unroll_seconds": round(self.seconds, 1)}

    def refresh(self, model: torch.nn.Module, cache: dict[str, np.ndarray], step: int, seed: int,
                device: torch.device) -> None:
        """Refine ``refresh_items`` seeded cache rows 1..k-1 times with ``model`` and put their re-rendered
        crop pairs in place of the pool's oldest (a function of seed, step and the weights)."""
        t0 = time.perf_counter()
        rng = np.random.default_rng([seed, step, 4099])
        n = min(self.spec.refresh_items, len(cache["T_hyp"]))
        rows = np.sort(rng.choice(len(cache["T_hyp"]), n, replace=False))
        steps = rng.integers(1, self.spec.iterations, size=n)  # each row refined 1..k-1 times
        if self._renderer is None:
            self._renderer = self._make_renderer()
        frames, targets, insts = {}, [], []
        for r in rows:
            scene_id, im_id, gt_id = (int(v) for v in cache["ids"][r])
            if (scene_id, im_id) not in frames:
                frames[scene_id, im_id] = self.ds.read_frame(scene_id, im_id)
            obj_id = int(cache["obj_id"][r])
            f = frames[scene_id, im_id]
            insts.append(Instance(scene_id, im_id, gt_id, obj_id))
            targets.append(CropTarget(f.rgb, f.camera.K, None, self.objects.index(obj_id),
                                      float(self.objects[obj_id].radius), cache["T_hyp"][r].astype(np.float64)))
        was_training = model.training
        model.eval()  # as inference runs it: BatchNorm on its running statistics
        ref = PoseRefiner(model, self._renderer, self.inputs, device)
        T = [t.T_cam_obj for t in targets]
        for it in range(1, self.spec.iterations):
            todo = np.flatnonzero(steps >= it)
            out = ref.refine([replace(targets[i], T_cam_obj=T[i]) for i in todo], 1)
            for i, Ti in zip(todo, out, strict=True):
                T[i] = Ti
        model.train(was_training)
        items = [render_item_at(self._renderer, self.objects, frames[inst.scene_id, inst.im_id], inst,
                                self.cache_spec, Ti) for inst, Ti in zip(insts, T, strict=True)]
        new = {k: np.stack([it[k] for it in items]) for k in items[0] if items[0][k] is not None}
        if not self.arrays:
            self.arrays = {k: np.zeros((self.spec.pool_items, *v.shape[1:]), v.dtype) for k, v in new.items()}
        slots = (self.cursor + np.arange(n)) % self.spec.pool_items
        for k, v in new.items():
            self.arrays[k][slots] = v
        self.cursor = int((self.cursor + n) % self.spec.pool_items)
        self.filled = min(self.spec.pool_items, self.filled + n)
        self.seconds += time.perf_counter() - t0

    def rows(self, n: int, seed: int, step: int, rank: int) -> np.ndarray:
        """n seeded rows of the filled part of the pool."""
        rng = np.random.default_rng([seed, step, rank, 4111])
        return np.sort(rng.choice(self.filled, size=n, replace=self.filled < n))

    def state(self) -> dict:
        """What a checkpoint keeps, so a resumed run trains on the same pool."""
        return {"arrays": self.arrays, "filled": self.filled, "cursor": self.cursor, "seconds": self.seconds}

    def load_state(self, st: dict | None) -> None:
        if st:
            self.arrays, self.filled, self.cursor = st["arrays"], st["filled"], st["cursor"]
            self.seconds = st["seconds"]
