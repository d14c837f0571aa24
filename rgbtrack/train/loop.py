"""The training loop: Adam with warm-up and cosine decay, clipping, AMP, DDP, atomic checkpoints, exact resume.

Every step is a function of (seed, step, weights): the batch rows and the augmentation draws are seeded
by the step, so a resumed run repeats an uninterrupted one bit for bit.
"""

from __future__ import annotations

import io
import logging
import math
import os
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from rgbtrack.config import Configurable
from rgbtrack.data.io import write_bytes_atomic
from rgbtrack.data.layouts import RUN_PATHS, as_glob
from rgbtrack.errors import RgbtrackError
from rgbtrack.models.bundle import BundleError, ModelEntry, build_net, load_bundle, save_bundle, with_legacy
from rgbtrack.models.info import count_parameters
from rgbtrack.models.precision import autocast, resolve_precision
from rgbtrack.train.augment import AugmentSpec
from rgbtrack.train.samples import CacheGenerations

log = logging.getLogger(__name__)


class TrainError(RgbtrackError):
    """The run cannot start or resume as asked."""


@dataclass(frozen=True)
class LoopSettings(Configurable):
    """cfg.train: steps, optimiser and schedule, and how often to log, validate and checkpoint.

    max_steps: optimiser steps of the run; batch_size: cache rows per step and process; lr: Adam's peak
    learning rate, reached after warmup_steps (linear) and decayed (cosine) to lr * min_lr_frac at max_steps;
    grad_clip: the gradient norm clipped to. log_every, val_every, image_every, ckpt_every: steps between
    scalars, validations, images and checkpoints (each also at the last step). A checkpoint is also written once
    ``ckpt_minutes`` of wall time have passed since the last one (0 or less: by steps only), so a run killed
    before its first ``ckpt_every`` resumes; keep_checkpoints: step_*.pt files kept besides last.pt and best.pt.
    Values: the ``train`` node of conf/train.yaml (``LoopSettings.from_config()``).
    """

    CONF: ClassVar[tuple[str, str]] = ("train.yaml", "train")

    max_steps: int
    batch_size: int
    lr: float
    min_lr_frac: float
    warmup_steps: int
    weight_decay: float
    grad_clip: float
    log_every: int
    val_every: int
    ckpt_every: int
    ckpt_minutes: float
    image_every: int
    keep_checkpoints: int


@dataclass(frozen=True)
class Hardware(Configurable):
    """cfg.trainer: device (cpu | cuda | auto, resolved by ``init_distributed``), precision (auto | bf16 | fp16 |
    fp32), distributed (join the torchrun process group) and threads (torch threads; None: the cores, or
    OMP_NUM_THREADS where set, per process).
    Values: conf/trainer/cpu.yaml (``Hardware.from_config()``; trainer=gpu or ddp's node over it)."""

    CONF: ClassVar[tuple[str, str]] = ("trainer/cpu.yaml", "")

    device: str
    precision: str
    distributed: bool
    threads: int | None


def lr_factor(step: int, warmup: int, max_steps: int, min_frac: float) -> float:
    """Linear warm-up to 1, then cosine decay to min_frac at max_steps."""
    if step < warmup:
        return (step + 1) / warmup
    p = min(1.0, (step - warmup) / max(1, max_steps - warmup))
    return min_frac + (1 - min_frac) * 0.5 * (1 + math.cos(math.pi * p))


def _step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(np.random.default_rng([seed, step, rank]).integers(2**62)))


def step_rows(n_items: int, batch: int, seed: int, step: int, rank: int, world: int) -> np.ndarray:
    """This process's cache rows at ``step``: one seeded draw for all processes, sliced by rank."""
    n = batch * world
    rows = np.random.default_rng([seed, step]).choice(n_items, size=n, replace=n_items < n)
    return np.sort(rows[rank::world][:batch])


def pairs_seen(n_items: int, batch: int, seed: int, steps: int, world: int,
               refresh_every: int = 0) -> dict[str, float]:
    """How much of the cache ``steps`` steps draw (all processes): distinct rows (a row of each cache
    generation counted apart, ``CacheGenerations``), and the mean number of times each drawn row is seen (a
    pair seen many times is learnt by heart, not from); batch: cache rows per step and process."""
    generations = steps // refresh_every + 1 if refresh_every else 1
    seen = np.zeros((generations, n_items), bool)
    drawn = 0
    for step in range(steps):
        n = batch * world
        seen[step // refresh_every if refresh_every else 0, step_rows(n_items, n, seed, step, 0, 1)] = True
        drawn += n
    distinct = int(seen.sum())
    return {"distinct_pairs_seen": distinct, "uses_per_pair": drawn / max(distinct, 1)}


class Trainer:
    """Trains one network of a task on a crop cache; rank 0 validates, logs and checkpoints.

    Args:
        task: RefinerTask or ScorerTask.
        net: constructor arguments of the network.
        cache: the training cache (see samples.load_cache), or the CacheGenerations that give each step's.
        run_dir: the run's folder (``RUN_PATHS``: checkpoints/, tb/ and bundle.pt).
        val: (frames, renderer factory) for validation, or None.
        provenance: written into the bundle (data folder, config...).
        init: a bundle or run folder whose weights a new run starts from (a resumed run keeps its own).
        hooks: more ``Hook``s, run after ``default_hooks``.
    """

    def __init__(self, task, net: dict, cache: dict[str, np.ndarray] | CacheGenerations, run_dir: Path,
                 loop: LoopSettings,
                 hw: Hardware, augment: AugmentSpec | None, seed: int, val=None, provenance: dict | None = None,
                 progress: bool = True, init: str | Path | None = None, hooks: list[Hook] | None = None):
        self.task, self.net_args, self.init = task, dict(net), init
        self.generations = cache if isinstance(cache, CacheGenerations) else None
        self._cache = None if self.generations else cache
        self.hooks = list(hooks or [])
        self.run_dir, self.loop, self.hw, self.augment, self.seed = Path(run_dir), loop, hw, augment, seed
        self.val, self.provenance, self.progress = val, dict(provenance or {}), progress
        self.rank, self.world = 0, 1
        if hw.distributed and dist.is_available() and dist.is_initialized():
            self.rank, self.world = dist.get_rank(), dist.get_world_size()
        self.device = torch.device(hw.device)
        torch.manual_seed(seed)  # the initial weights are part of the run's seed
        self.model = build_net(task.kind, net).to(self.device, memory_format=torch.channels_last)
        self.ddp = None
        if self.world > 1:
            self.ddp = torch.nn.parallel.DistributedDataParallel(self.model)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=loop.lr, weight_decay=loop.weight_decay)
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, lambda s: lr_factor(s, loop.warmup_steps, loop.max_steps, loop.min_lr_frac))
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=hw.precision == "fp16")
        self.step = 0
        self.best: dict | None = None
        self.tb = None  # the run's tensorboard writer while fit runs (lead process)
        self.step_was_best = False  # set by the Validator hook when this step's validation is the best
        self.last_val: dict | None = None
        self._renderer = None
        self._last_batch = None

    # ---- checkpoints ------------------------------------------------------------------------------------

    def path(self, key: str, **fmt) -> Path:
        """The file or folder ``RUN_PATHS[key]`` of this run."""
        return self.run_dir / RUN_PATHS[key].format(**fmt)

    @property
    def ckpt_dir(self) -> Path:
        return self.path("checkpoints")

    def _state(self) -> dict:
        """Tensors and plain values only, so that a checkpoint loads with ``weights_only=True`` (no code runs
        from a run folder someone else made)."""
        name, keys, pos, has_gauss, gauss = np.random.get_state()
        return {
            "kind": self.task.kind, "net": self.net_args, "step": self.step, "model": self.model.state_dict(),
            "optimizer": self.opt.state_dict(), "scheduler": self.sched.state_dict(),
            "scaler": self.scaler.state_dict(), "best": _plain(self.best), "last_val": _plain(self.last_val),
            "rng": {"torch": torch.get_rng_state(), "python": random.getstate(),
                    "numpy": {"name": str(name), "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                              "has_gauss": int(has_gauss), "gauss": float(gauss)}},
        }

    def save_checkpoint(self, best: bool = False) -> None:
        buf = io.BytesIO()
        torch.save(self._state(), buf)
        data = buf.getvalue()
        write_bytes_atomic(self.path("checkpoint", step=self.step), data)
        write_bytes_atomic(self.path("last"), data)
        if best:
            write_bytes_atomic(self.path("best"), data)
        old = sorted(self.run_dir.glob(as_glob(RUN_PATHS["checkpoint"])))[: -self.loop.keep_checkpoints or None]
        for p in old:
            p.unlink(missing_ok=True)

    def resume(self) -> bool:
        """Load ``checkpoints/last.pt`` when the run folder has one; refuse a run of another network."""
        path = self.path("last")
        if not path.is_file():
            return False
        try:
            st = torch.load(path, map_location=self.device, weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unpickling failure means the same thing here
            raise TrainError(f"{path}: not a checkpoint this version loads ({type(e).__name__}: corrupt, or written "
                             f"before checkpoints held tensors and plain values only); delete it to restart") from None
        if st.get("kind") != self.task.kind or st.get("net") != self.net_args:
            raise TrainError(f"{self.run_dir} holds a {st.get('kind')} run with network {st.get('net')}; "
                             f"use another out= for {self.task.kind} {self.net_args}")
        self.model.load_state_dict(st["model"])
        self.opt.load_state_dict(st["optimizer"])
        self.sched.load_state_dict(st["scheduler"])
        self.scaler.load_state_dict(st["scaler"])
        self.step, self.best, self.last_val = st["step"], st["best"], st["last_val"]
        torch.set_rng_state(st["rng"]["torch"].cpu())
        r = st["rng"]["numpy"]
        np.random.set_state((r["name"], r["keys"].numpy().astype(np.uint32), r["pos"], r["has_gauss"], r["gauss"]))
        random.setstate(st["rng"]["python"])
        return True

    def init_weights(self, path: str | Path) -> None:
        """Start from the weights of a bundle, or a run folder's bundle, of the same network (fine-tuning,
        e.g. a new object from another object's bundle); optimiser and schedule start afresh."""
        try:
            entry = load_bundle(path, require=(self.task.kind,))[self.task.kind]
        except BundleError as e:
            raise TrainError(f"init: {e}") from None
        if with_legacy(self.task.kind, entry.net) != with_legacy(self.task.kind, self.net_args):
            raise TrainError(f"init={path}: its {self.task.kind} network {entry.net} is not this run's "
                             f"{self.net_args}; set size= and model.* as it was trained")
        self.model.load_state_dict(entry.state_dict)
        self.provenance["init"] = str(path)

    # ---- one step ---------------------------------------------------------------------------------------

    def _autocast(self):
        return autocast(self.hw.precision, self.device)

    def cache_at(self, step: int) -> dict[str, np.ndarray]:
        """The cache ``step`` draws from (its generation's, with CacheGenerations)."""
        return self.generations.at(step) if self.generations else self._cache

    @property
    def cache(self) -> dict[str, np.ndarray]:
        """The cache of the current step (of the last one once the run is done: no generation is rendered
        only to be counted)."""
        return self.cache_at(min(self.step, self.loop.max_steps - 1))

    def batch_at(self, step: int):
        """This process's batch of ``step``: seeded rows of the cache, augmented with seeded draws."""
        cache = self.cache_at(step)
        rows = step_rows(self.task.n_items(cache), self.items_per_step, self.seed, step, self.rank, self.world)
        g = _step_generator(self.seed, step, self.rank)
        return self.task.make_batch(cache, rows, self.augment, g, self.device)

    def optimize(self, batch) -> dict[str, float]:
        """One forward, backward and optimiser step on a batch already in memory."""
        model = self.ddp or self.model
        model.train()
        with self._autocast():
            loss, parts = self.task.loss(model, batch)
        self.opt.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.unscale_(self.opt)
        gnorm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.loop.grad_clip)
        self.scaler.step(self.opt)
        self.scaler.update()
        self.sched.step()
        return {"loss": float(loss.detach()), "grad_norm": float(gnorm), **{k: float(v) for k, v in parts.items()}}

    def train_step(self) -> dict[str, float]:
        batch = self.batch_at(self.step)
        logs = self.optimize(batch)
        self.step += 1
        self._last_batch = batch
        return logs

    @property
    def items_per_step(self) -> int:
        return self.task.items_per_step(self.loop.batch_size, self.cache)

    # ---- validation and logging (rank 0) ----------------------------------------------------------------

    def renderer(self):
        """The validation renderer, made on first use (val = (frames, renderer factory))."""
        if self._renderer is None:
            self._renderer = self.val[1]()
        return self._renderer

    def validate(self) -> dict[str, float]:
        frames, _ = self.val
        self.model.eval()
        with torch.no_grad():
            m = self.task.validate(self.model, frames, self.renderer(), self.seed, self.device)
        self.model.train()
        return {k: float(v) for k, v in m.items()}

    def fit(self) -> dict:
        """Train to max_steps (resuming if possible), then write bundle.pt; returns the final metrics.

        On the lead process the hooks (``default_hooks``, then the constructor's ``hooks``) see the run
        begin, every step end and the run end, in that order: logging, validation and checkpoints live there,
        so a new head or sample source changes its task, not this loop."""
        from torch.utils.tensorboard import SummaryWriter

        lead = self.rank == 0
        resumed = self.resume()
        if not resumed and self.init is not None:
            self.init_weights(self.init)
        if lead and not resumed:
            log.info("no checkpoint in %s: starting from step 0%s", self.ckpt_dir,
                     f" with the weights of {self.init}" if self.init is not None else "")
        hooks = [*default_hooks(), *self.hooks] if lead else []
        # A checkpoint at step N follows that step's logs: a resumed run drops only what came after it.
        self.tb = None
        if lead:
            self.tb = SummaryWriter(str(self.path("tb")), purge_step=self.step + 1 if resumed else None)
        if lead:
            self.provenance["model"] = self.task.describe(self.model)
            log.info("%s%s; %d cache items; %d processes; %s on %s", self.provenance["model"],
                     f"; resumed at step {self.step}" if resumed else "", self.task.n_items(self.cache), self.world,
                     self.hw.precision, self.device)
        bar = tqdm(total=self.loop.max_steps, initial=self.step, desc=f"train {self.task.kind}", unit="step",
                   disable=not (lead and self.progress))
        for h in hooks:
            h.before_train(self)
        while self.step < self.loop.max_steps:
            logs = self.train_step()
            bar.update(1)
            bar.set_postfix(loss=f"{logs['loss']:.4f}")
            self.step_was_best = False
            for h in hooks:
                h.after_step(self, logs)
        bar.close()
        if self.world > 1:
            dist.barrier()
        if lead:
            for h in hooks:
                h.after_train(self)
            self.tb.flush()
            self.tb.close()
            self.export_bundle()
        return {"step": self.step, "best": self.best, "last_val": self.last_val}

    def export_bundle(self) -> Path:
        """RUNDIR/bundle.pt with the best validated weights (the last ones without validation)."""
        best_path = self.path("best")
        state = (torch.load(best_path, map_location="cpu", weights_only=True)["model"] if best_path.is_file()
                 else self.model.state_dict())
        prov = {**self.provenance, "steps": self.step, "samples_seen": self.step * self.loop.batch_size * self.world,
                **pairs_seen(self.task.n_items(self.cache), self.items_per_step, self.seed, self.step, self.world,
                             self.generations.refresh_every if self.generations else 0),
                **(self.generations.stats() if self.generations else {}),
                "parameters": count_parameters(self.model), "best": self.best, "last_val": self.last_val}
        entry = ModelEntry(kind=self.task.kind, net=self.net_args, inputs=self.task.inputs, state_dict=state,
                           provenance=_plain(prov))
        return save_bundle(self.path("bundle"), {self.task.kind: entry})



class Hook:
    """What ``Trainer.fit`` calls on the lead process: once before the first step, after every step (with the
    step's logs; ``trainer.step`` is the number of steps done), once after the last. ``trainer.tb`` is the
    run's tensorboard writer."""

    def before_train(self, trainer: Trainer) -> None:  # noqa: B027 - hooks implement what they need
        pass

    def after_step(self, trainer: Trainer, logs: dict[str, float]) -> None:  # noqa: B027
        pass

    def after_train(self, trainer: Trainer) -> None:  # noqa: B027
        pass


def _due(trainer: Trainer, every: int) -> bool:
    return trainer.step % every == 0 or trainer.step == trainer.loop.max_steps


class ScalarLogger(Hook):
    """The step's logs as ``train/*`` every ``log_every`` steps and at the last, with the learning rate and
    the samples per second since the run (re)started."""

    def before_train(self, trainer):
        self.t0, self.s0 = time.perf_counter(), trainer.step

    def after_step(self, trainer, logs):
        if not _due(trainer, trainer.loop.log_every):
            return
        for k, v in logs.items():
            trainer.tb.add_scalar(f"train/{k}", v, trainer.step)
        trainer.tb.add_scalar("train/lr", trainer.sched.get_last_lr()[0], trainer.step)
        rate = (trainer.step - self.s0) * trainer.loop.batch_size * trainer.world / (time.perf_counter() - self.t0)
        trainer.tb.add_scalar("train/samples_per_s", rate, trainer.step)


class ImageLogger(Hook):
    """Every ``image_every`` steps and at the last: the task's images of the last batch and, where the task
    draws them (``val_images``), of its validation frames."""

    def after_step(self, trainer, logs):
        if not _due(trainer, trainer.loop.image_every):
            return
        trainer.task.log_images(trainer.tb, trainer._last_batch, trainer.step)
        draw = getattr(trainer.task, "val_images", None)
        if trainer.val is not None and draw is not None:
            trainer.tb.add_image("val/before_after", draw(trainer.model, trainer.val[0], trainer.renderer(),
                                                          trainer.seed, trainer.device), trainer.step,
                                 dataformats="HWC")


class Validator(Hook):
    """Every ``val_every`` steps and at the last: validation (``val/*``); a better result than the best so far
    (``task.better``) becomes the best and marks the step (``trainer.step_was_best``) for the checkpoint."""

    def after_step(self, trainer, logs):
        if trainer.val is None or not _due(trainer, trainer.loop.val_every):
            return
        trainer.last_val = trainer.validate()
        for k, v in trainer.last_val.items():
            trainer.tb.add_scalar(f"val/{k}", v, trainer.step)
        if trainer.task.better(trainer.last_val, trainer.best):
            trainer.best = {"step": trainer.step, **trainer.last_val}
            trainer.step_was_best = True
        log.info("step %d val %s", trainer.step, {k: round(v, 4) for k, v in trainer.last_val.items()})


class Checkpointer(Hook):
    """A checkpoint every ``ckpt_every`` steps, at the last, after a best validation, and once ``ckpt_minutes``
    of wall time have passed since the last one."""

    def before_train(self, trainer):
        self.last = time.perf_counter()

    def after_step(self, trainer, logs):
        minutes = trainer.loop.ckpt_minutes
        by_time = minutes > 0 and time.perf_counter() - self.last >= 60 * minutes
        if _due(trainer, trainer.loop.ckpt_every) or trainer.step_was_best or by_time:
            trainer.save_checkpoint(best=trainer.step_was_best)
            self.last = time.perf_counter()


def default_hooks() -> list[Hook]:
    """Logging, images, validation, then checkpoints (the last reads the validation's best)."""
    return [ScalarLogger(), ImageLogger(), Validator(), Checkpointer()]

def _plain(x):
    """Numbers, strings, lists and dicts only (a bundle loads with weights_only=True)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.generic,)):
        return x.item()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return str(x)


def init_distributed(hw: Hardware) -> Hardware:
    """Join the torchrun process group (gloo on the CPU, NCCL on CUDA) and pick this process's device."""
    device = hw.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise TrainError("trainer asks for CUDA but torch sees no GPU (use trainer=cpu)")
    if hw.distributed:
        if "RANK" not in os.environ:
            raise TrainError("trainer=ddp needs torchrun: torchrun --nproc_per_node=N -m rgbtrack.train ...")
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if device == "cuda" else "gloo")
        if device == "cuda":
            local = int(os.environ.get("LOCAL_RANK", 0))
            torch.cuda.set_device(local)
            device = f"cuda:{local}"
    threads = hw.threads
    if threads is None and device == "cpu":
        world = int(os.environ.get("WORLD_SIZE", 1)) if hw.distributed else 1
        # OMP_NUM_THREADS, where set, is this process's share of the cores (a parallel test run sets 1)
        cores = int(os.environ.get("OMP_NUM_THREADS") or os.cpu_count() or 1)
        threads = max(1, cores // world)
    if threads:
        torch.set_num_threads(threads)
    precision = resolve_precision(hw.precision, device, key="trainer.precision")
    return Hardware(device=device, precision=precision, distributed=hw.distributed,
                    threads=threads)
