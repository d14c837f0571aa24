"""``python -m rgbtrack.eval pred=DIR gt=DIR out=DIR [mesh=FILE] [units=auto] [plots=true]``: score tracking.

With ``pred=RESULTS.csv gt=BOP_DATASET [split=test]``: BOP19 AR (VSD, MSSD, MSPD) into OUT/metrics.json.

Writes OUT/metrics.json (per method: per sequence and all frames pooled), OUT/table_tracking.{md,csv}
(the paper's Table I), OUT/table_recovery.{md,csv} (Table II, with gen_data's BOP copy beside gt),
OUT/table_scale.{md,csv} (Table III, where tracker outputs hold scale.json) and OUT/plots/*.png (Fig. 6).
The run is ``rgbtrack.eval.pipeline``; layouts: ``rgbtrack.eval.sequences``; outputs: ``rgbtrack.eval.report``.
"""

from __future__ import annotations

import json

import hydra
from omegaconf import DictConfig

from rgbtrack.config import CONF_DIR
from rgbtrack.errors import main_guard
from rgbtrack.eval.pipeline import run


@hydra.main(config_path=str(CONF_DIR), config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    with main_guard("eval"):
        print(json.dumps(run(cfg)))


if __name__ == "__main__":
    main()
