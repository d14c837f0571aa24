"""An evaluation run from a composed ``eval`` config: tracker outputs against ground truth, or a BOP results
CSV against a BOP dataset; ``python -m rgbtrack.eval`` is a thin entry over ``run``."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from rgbtrack.data.io import write_json_atomic
from rgbtrack.data.layouts import EVAL_PATHS
from rgbtrack.eval.bop_results import evaluate_bop
from rgbtrack.eval.report import write_report
from rgbtrack.eval.sequences import evaluate
from rgbtrack.render import renderer_from_config


def run(cfg: DictConfig) -> dict:
    """Evaluate and write the outputs; -> {method: overall metrics} (printed as one JSON line).

    pred a .csv file: BOP19 AR of BOP results against the BOP dataset ``gt`` (split ``split``), into
    OUT/metrics.json (``EVAL_PATHS["metrics"]``)."""
    if str(cfg.pred).endswith(".csv"):
        res = evaluate_bop(cfg.pred, cfg.gt, cfg.split, renderer_from_config(cfg.renderer))
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        write_json_atomic(Path(cfg.out) / EVAL_PATHS["metrics"],
                          {"bop19": res, "pred": str(cfg.pred), "gt": str(cfg.gt)})
        return {"out": str(cfg.out), **{k: round(v, 4) if isinstance(v, float) else v for k, v in res.items()}}
    settings = {k: (None if cfg[k] is None else str(cfg[k])) for k in ("pred", "gt", "out", "mesh", "units")}
    ev = evaluate(cfg.pred, cfg.gt, mesh=cfg.mesh, units=cfg.units, exclude=[cfg.out])
    res = write_report(cfg.out, ev, plots=bool(cfg.plots), settings=settings)
    rounded = {m: {k: round(v, 4) if isinstance(v, float) else v for k, v in r["overall"].items()}
               for m, r in res["metrics"].items()}
    return {"out": str(cfg.out), **rounded}
