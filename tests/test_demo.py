"""The README's quick path end to end: a generated sequence, tracked with the shipped bundle, evaluated."""

from __future__ import annotations

import json

import pytest

from rgbtrack.cli import SHIPPED_BUNDLE
from tests.conftest import run_cli


@pytest.mark.slow
def test_quick_path_with_the_shipped_bundle(sequence_data, tmp_path):
    runs = tmp_path / "runs"
    # The README's three commands, on a shorter sequence (smooth, fast, a full occlusion, smooth): gen_data's
    # run is the session's shared one (tests/conftest.py SEQUENCES["box"]).
    data = sequence_data("box")
    run_cli("track", f"seq={data / 'sequences' / '000000'}", f"bundle={SHIPPED_BUNDLE}",
            f"out={runs / 'quick' / '000000'}", "units=m", "video=true", "progress=false")
    run_cli("eval", f"pred={runs / 'quick'}", f"gt={data}", f"out={runs / 'eval'}")
    assert (runs / "quick" / "000000" / "overlay.mp4").stat().st_size > 10_000
    metrics = json.loads((runs / "eval" / "metrics.json").read_text())
    (method,) = metrics["methods"]
    overall = metrics["methods"][method]["overall"]
    assert overall["frames"] == 34 and overall["missing"] == 0
    assert overall["adds_auc"] > 0.4, overall  # measured 0.55; untrained weights score 0.0 here
    assert "| all (pooled)" in (runs / "eval" / "table_tracking.md").read_text()
