"""``python -m rgbtrack.track seq=DIR bundle=FILE|RUNDIR out=OUTDIR [units=...] [mode=...] [overwrite=true]``.

Tracks one object, or several together (masks/<first>_<name>.png with mesh/<name>.obj, or mask=[...]
mesh=[...] lists), each then into OUT/<name>/. Writes the tracker's output folder
(``rgbtrack.data.layouts.TrackOutput``):
OUT/ob_in_cam/<frame stem>.txt (4x4 T_cam_obj, metres, the mesh's own frame; with scale recovery, the
mesh scaled by the factor in OUT/scale.json), OUT/results_bop.csv, OUT/track_log.csv (state, score and
the loss tests per frame), OUT/summary.json, and on request overlay PNGs / an mp4. Frames without a
trusted pose still get the filter's prediction (flagged in the log). The run is ``rgbtrack.infer.pipeline``.
"""

from __future__ import annotations

import json

import hydra
from omegaconf import DictConfig

from rgbtrack.config import CONF_DIR
from rgbtrack.errors import main_guard
from rgbtrack.infer.pipeline import run


@hydra.main(config_path=str(CONF_DIR), config_name="track", version_base="1.3")
def main(cfg: DictConfig) -> None:
    with main_guard("track"):
        print(json.dumps(run(cfg)))


if __name__ == "__main__":
    main()
