"""``python -m rgbtrack.export refiner=RUNDIR scorer=RUNDIR [segmenter=RUNDIR] out=FILE``: one bundle for
inference from the runs of its networks."""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig

from rgbtrack.config import CONF_DIR
from rgbtrack.errors import main_guard
from rgbtrack.models.bundle import BundleError, bundle_path, load_bundle, save_bundle


def join_runs(refiner: str | Path, scorer: str | Path, out: str | Path, segmenter: str | Path | None = None) -> dict:
    """Write ``out`` holding the refiner of one run, the scorer of another and optionally the segmenter of a
    third (the 2D tracker and detector); checks each first."""
    entries = {"refiner": load_bundle(refiner, require=("refiner",))["refiner"],
               "scorer": load_bundle(scorer, require=("scorer",))["scorer"]}
    if entries["refiner"].inputs["depth_input"] != entries["scorer"].inputs["depth_input"]:
        raise BundleError(f"{bundle_path(refiner)} and {bundle_path(scorer)}: one uses observed depth, the other not")
    if segmenter:
        entries["segmenter"] = load_bundle(segmenter, require=("segmenter",))["segmenter"]
        trained = set(entries["refiner"].provenance.get("objects") or {})
        names = set(entries["segmenter"].inputs.get("names") or [])
        if trained and names and not names & trained:
            raise BundleError(f"{bundle_path(segmenter)}: its segmenter was trained on {sorted(names)}, the refiner "
                              f"on {sorted(trained)}")
    save_bundle(out, entries)
    load_bundle(out, require=tuple(entries))
    return {"out": str(out), **{k: {"steps": e.provenance.get("steps"), "model": e.provenance.get("model"),
                                   "best": e.provenance.get("best")} for k, e in entries.items()}}


@hydra.main(config_path=str(CONF_DIR), config_name="export", version_base="1.3")
def main(cfg: DictConfig) -> None:
    with main_guard("export"):
        print(json.dumps(join_runs(cfg.refiner, cfg.scorer, cfg.out, cfg.get("segmenter"))))


if __name__ == "__main__":
    main()
