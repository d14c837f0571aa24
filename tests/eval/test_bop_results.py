"""BOP19 AR of a BOP results CSV: perfect estimates score 1, missing ones fail, broken files are refused."""

from __future__ import annotations

import json

import pytest

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import LayoutError, read_bop_results
from rgbtrack.eval.bop_results import MIN_VISIB
from tests.conftest import run_cli


def _csv(path, rows):
    lines = ["scene_id,im_id,obj_id,score,R,t,time"]
    for s, i, o, T in rows:
        R, t = T[:3, :3].ravel(), T[:3, 3] * 1000.0
        lines.append(f"{s},{i},{o},1.0,{' '.join(map(str, R))},{' '.join(map(str, t))},0.1")
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def small_seq(sequence_data):
    """The session's scene=small box sequence (44 frames, 160x120: a full occlusion, leaving the frame)."""
    return sequence_data("small_box")


@pytest.mark.slow
def test_perfect_and_partly_missing_results(small_seq, tmp_path):
    ds = BopDataset(small_seq, "test")
    rows = [(0, i, g.obj_id, g.T_cam_obj) for i in ds.im_ids(0) for g in ds.gt(0, i)]
    _csv(tmp_path / "perfect.csv", rows)
    run_cli("eval", f"pred={tmp_path / 'perfect.csv'}", f"gt={small_seq}", f"out={tmp_path / 'p'}")
    perfect = json.loads((tmp_path / "p" / "metrics.json").read_text())["bop19"]
    assert perfect["ar"] == pytest.approx(1.0) and perfect["missing"] == 0
    # Odd images get an estimate a metre too far: wrong by every BOP19 threshold.
    far = [(s, i, o, T.copy()) for s, i, o, T in rows]
    for _, i, _, T in far:
        if i % 2:
            T[2, 3] += 1.0
    _csv(tmp_path / "half.csv", far)
    run_cli("eval", f"pred={tmp_path / 'half.csv'}", f"gt={small_seq}", f"out={tmp_path / 'h'}")
    half = json.loads((tmp_path / "h" / "metrics.json").read_text())["bop19"]
    # The targets: instances at least 10 % visible (the sequence's full occlusion and its exit are not).
    targets = [i for i in ds.im_ids(0) for info in ds.gt_info(0, i) if info.visib_fract >= MIN_VISIB]
    assert half["targets"] == perfect["targets"] == len(targets) < len(rows)
    n_even = sum(1 for i in targets if i % 2 == 0)
    assert half["ar"] == pytest.approx(n_even / len(targets), abs=0.02)


def test_broken_results_are_refused(tmp_path):
    (tmp_path / "bad.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n0,0,1,1.0,1 2 3,0 0 0,0\n")
    with pytest.raises(LayoutError, match="row 2 is not a BOP result"):
        read_bop_results(tmp_path / "bad.csv")
    with pytest.raises(LayoutError, match="results file not found"):
        read_bop_results(tmp_path / "none.csv")
