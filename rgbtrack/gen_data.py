"""``python -m rgbtrack.gen_data``: randomized, physics-driven renders of CAD models in BOP format.

Examples::

    python -m rgbtrack.gen_data n=100                       # shipped demo objects -> data/gen
    python -m rgbtrack.gen_data n=10000 out=DIR objects=[a.obj,b.ply] units=mm workers=2
    python -m rgbtrack.gen_data n=4 mode=sequence out=DIR   # tracking sequences
    python -m rgbtrack.gen_data n=100000 shard=3 num_shards=32   # one task of a cluster job array
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from rgbtrack.cli import builtin_object
from rgbtrack.config import CONF_DIR, plain, value
from rgbtrack.data.synth.job import GenJob, run
from rgbtrack.data.synth.scenes import SceneConfig
from rgbtrack.errors import main_guard


def job_from_config(cfg: DictConfig) -> GenJob:
    """Build the job from a composed gen_data config (also used by tests with Hydra's compose API)."""
    if cfg.objects is None:
        objects = [builtin_object(n) for n in cfg.object_set.builtin]
        units = str(cfg.object_set.units)
    else:
        objects = [Path(p) for p in (cfg.objects if OmegaConf.is_list(cfg.objects) else [cfg.objects])]
        units = str(cfg.units)
    return GenJob(
        n=value(cfg, "n", int), out=Path(cfg.out), objects=objects, units=units, seed=value(cfg, "seed", int),
        workers=value(cfg, "workers", int), shard=value(cfg, "shard", int), num_shards=value(cfg, "num_shards", int),
        mode=str(cfg.mode), renderer=str(cfg.renderer.backend), renderer_args=plain(cfg.renderer.args),
        backgrounds=None if cfg.backgrounds is None else Path(cfg.backgrounds), rgb_ext=str(cfg.rgb_ext),
        scene=SceneConfig.from_config(cfg.scene), progress=value(cfg, "progress", bool),
    )


@hydra.main(config_path=str(CONF_DIR), config_name="gen_data", version_base="1.3")
def main(cfg: DictConfig) -> None:
    with main_guard("gen_data"):
        summary = run(job_from_config(cfg))
        seqs = summary.pop("sequences")
        print(json.dumps(summary))
        for s in seqs:
            print(json.dumps({"sequence": s["scene_id"], **s["difficulty"]}))


if __name__ == "__main__":
    main()
