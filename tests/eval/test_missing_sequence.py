"""A method without output for a ground-truth sequence: its frames count as failed (and a warning), never a
silently better average over the sequences it has."""

from __future__ import annotations

import logging
import shutil

import pytest

from rgbtrack.data.layouts import TrackOutput, read_pose
from rgbtrack.eval.sequences import evaluate


@pytest.fixture
def gt_and_pred(sequence_data, tmp_path):
    """Two gt sequences (copies of the small box sequence) and a perfect tracker output for only the first."""
    src = sequence_data("small_box") / "sequences" / "000000"
    gt = tmp_path / "gt"
    for name in ("a", "b"):
        shutil.copytree(src, gt / name, ignore=shutil.ignore_patterns("depth"))
    pred = tmp_path / "pred" / "method"
    out = TrackOutput.create(pred / "a")
    for p in sorted((gt / "a" / "annotated_poses").glob("*.txt")):
        out.write_pose(p.stem, read_pose(p))
    return gt, pred


def test_a_missing_sequence_is_all_failed_frames(gt_and_pred, caplog):
    gt, pred = gt_and_pred
    with caplog.at_level(logging.WARNING):
        m = evaluate(pred, gt).metrics()["method"]
    assert any("no output for sequence b" in r.getMessage() for r in caplog.records)
    assert m["sequences"]["a"]["recall"] == 1.0 and m["sequences"]["b"]["recall"] == 0.0
    assert m["overall"]["recall"] == pytest.approx(0.5) and m["overall"]["sequences"] == 2
    assert m["sequences"]["b"]["missing"] == m["sequences"]["b"]["frames"] > 0
