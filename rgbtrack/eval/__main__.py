"""``python -m rgbtrack.eval pred=DIR gt=DIR out=DIR [mesh=FILE] [units=auto] [plots=true]``: score tracking.

With ``pred=RESULTS.csv gt=BOP_DATASET [split=test]``: BOP19 AR (VSD, MSSD, MSPD) into OUT/metrics.json.

Writes OUT/metrics.json (per method: per sequence and all frames pooled), OUT/table_tracking.{md,csv}
(the paper's Table I), OUT/table_recovery.{md,csv} (Table II, with gen_data's BOP copy beside gt),
OUT/table_scale.{md,csv} (Table III, where tracker outputs hold scale.json) and OUT/plots/*.png (Fig. 6).
Layouts: ``rgbtrack.eval.sequences``; outputs: ``rgbtrack.eval.report``.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig

from rgbtrack.config import CONF_DIR
from rgbtrack.data.io import write_json_atomic
from rgbtrack.errors import main_guard
from rgbtrack.eval.bop_results import evaluate_bop
from rgbtrack.eval.report import write_report
from rgbtrack.eval.sequences import evaluate


def run(cfg: DictConfig) -> dict:
    """Evaluate and write the outputs; -> {method: overall metrics} (printed as one JSON line).

    pred a .csv file: BOP19 AR of BOP results against the BOP dataset ``gt`` (split ``split``)."""
    if str(cfg.pred).endswith(".csv"):
        res = evaluate_bop(cfg.pred, cfg.gt, cfg.split, cfg.renderer.backend)
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        write_json_atomic(Path(cfg.out) / "metrics.json", {"bop19": res, "pred": str(cfg.pred), "gt": str(cfg.gt)})
        return {"out": str(cfg.out), **{k: round(v, 4) if isinstance(v, float) else v for k, v in res.items()}}
    settings = {k: (None if cfg[k] is None else str(cfg[k])) for k in ("pred", "gt", "out", "mesh", "units")}
    ev = evaluate(cfg.pred, cfg.gt, mesh=cfg.mesh, units=cfg.units, exclude=[cfg.out])
    res = write_report(cfg.out, ev, plots=bool(cfg.plots), settings=settings)
    rounded = {m: {k: round(v, 4) if isinstance(v, float) else v for k, v in r["overall"].items()}
               for m, r in res["metrics"].items()}
    return {"out": str(cfg.out), **rounded}


@hydra.main(config_path=str(CONF_DIR), config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    with main_guard("eval"):
        print(json.dumps(run(cfg)))


if __name__ == "__main__":
    main()
