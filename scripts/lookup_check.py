"""Does the refiner compare the two crops, or look the answer up from the rendered crop alone?

Two runs of the same network, seed and steps on the same training cache: one on the observed crops, one
whose observed crops are replaced by uniform noise (so only the rendered crop carries information). If the
noise run's training loss reaches the real run's, the network learnt a lookup from the rendered crop (the
hypothesis pose) to the answer, not a comparison. Both runs use the config's augmentation of the rendered
crop and none of the observed one (noise needs none). Prints each run's loss over the last 10 % of the
steps and their ratio (noise / real; well above 1: the observed crop is used).

    python scripts/lookup_check.py data=data/box [steps=300] [any train override, e.g. model.head=regression]
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

from rgbtrack.cli import compose, split_keys
from rgbtrack.config import build, value
from rgbtrack.data.objects import load_dataset_objects
from rgbtrack.errors import main_guard
from rgbtrack.train.augment import AugmentSpec
from rgbtrack.train.build import pair_setup
from rgbtrack.train.loop import Hardware, LoopSettings, Trainer, init_distributed
from rgbtrack.train.samples import build_cache, check_data_dir, load_cache


def _losses(task, net, cache, cfg, steps: int, augment) -> np.ndarray:
    hw = init_distributed(Hardware.from_config(cfg.trainer, distributed=False))
    loop = LoopSettings.from_config(cfg.train, max_steps=steps)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(task, net, cache, Path(tmp), loop, hw, augment, value(cfg, "seed", int), progress=False)
        return np.array([trainer.train_step()["loss"] for _ in range(steps)])


def main(argv: list[str]) -> None:
    args, overrides = split_keys(argv, {"steps": "300"})
    steps = int(args["steps"])
    cfg = compose("train", overrides)
    data = Path(cfg.data)
    task, net, _, _, _, spec = pair_setup(cfg, check_data_dir(data), load_dataset_objects(data))
    cache = load_cache(build_cache(data, spec, progress=False))
    # the rendered crop's jitter only: every observed-crop op off
    augment = build(AugmentSpec, cfg.augment, where="augment")
    rendered_only = dataclasses.replace(augment, **{f.name: 0.0 for f in dataclasses.fields(augment)
                                                 if f.name.startswith("p_") and f.name != "p_rendered_color"})
    real = _losses(task, net, cache, cfg, steps, rendered_only)
    rng = np.random.default_rng(0)
    noise = {**cache, "rgb_B": rng.integers(0, 256, size=cache["rgb_B"].shape, dtype=np.uint8)}
    looked_up = _losses(task, net, noise, cfg, steps, rendered_only)
    tail = max(1, steps // 10)
    a, b = real[-tail:].mean(), looked_up[-tail:].mean()
    print(f"{task.kind} ({net.get('head', 'regression')} head), {steps} steps on {len(cache['rgb_A'])} cache items: "
          f"loss at the start {real[:tail].mean():.4f} / {looked_up[:tail].mean():.4f}, over the last {tail} steps "
          f"{a:.4f} on the observed crops, {b:.4f} on noise")
    print(f"ratio {b / a:.3f}")


if __name__ == "__main__":
    with main_guard("lookup_check"):
        main(sys.argv[1:])
