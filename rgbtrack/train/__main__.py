"""``python -m rgbtrack.train``: train the RGB-only refiner or scorer on a gen_data folder.

Examples::

    python -m rgbtrack.train model=refiner data=data/box out=runs/refiner train.max_steps=3000
    python -m rgbtrack.train model=scorer data=data/box out=runs/scorer size=full trainer=gpu
    torchrun --nproc_per_node=2 -m rgbtrack.train trainer=ddp model=refiner data=DIR out=RUNDIR

A RUNDIR that holds checkpoints/last.pt is resumed; the run ends with RUNDIR/bundle.pt.
"""

from __future__ import annotations

import json

import hydra
import torch.distributed as dist
from omegaconf import DictConfig

from rgbtrack.config import CONF_DIR
from rgbtrack.errors import main_guard
from rgbtrack.train.build import run


@hydra.main(config_path=str(CONF_DIR), config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        with main_guard("train"):
            result = run(cfg)
            if not dist.is_initialized() or dist.get_rank() == 0:
                print(json.dumps(result, default=float))
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


if __name__ == "__main__":
    main()
