"""``python -m rgbtrack.export refiner=RUNDIR scorer=RUNDIR out=FILE``: one bundle for inference from two runs."""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig

from rgbtrack.config import CONF_DIR
from rgbtrack.errors import main_guard
from rgbtrack.models.bundle import BundleError, bundle_path, load_bundle, save_bundle


def join_runs(refiner: str | Path, scorer: str | Path, out: str | Path) -> dict:
    """Write ``out`` holding the refiner of one run and the scorer of another; checks both first."""
    ref = load_bundle(refiner, require=("refiner",))["refiner"]
    sco = load_bundle(scorer, require=("scorer",))["scorer"]
    if ref.inputs["depth_input"] != sco.inputs["depth_input"]:
        raise BundleError(f"{bundle_path(refiner)} and {bundle_path(scorer)}: one uses observed depth, the other not")
    save_bundle(out, {"refiner": ref, "scorer": sco})
    load_bundle(out, require=("refiner", "scorer"))
    return {"out": str(out), **{k: {"steps": e.provenance.get("steps"), "model": e.provenance.get("model"),
                                   "best": e.provenance.get("best")} for k, e in (("refiner", ref), ("scorer", sco))}}


@hydra.main(config_path=str(CONF_DIR), config_name="export", version_base="1.3")
def main(cfg: DictConfig) -> None:
    with main_guard("export"):
        print(json.dumps(join_runs(cfg.refiner, cfg.scorer, cfg.out)))


if __name__ == "__main__":
    main()
