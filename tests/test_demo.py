"""The README's quick path end to end: a generated sequence, tracked with the shipped bundle, evaluated."""

from __future__ import annotations

import json

from rgbtrack.cli import SHIPPED_BUNDLE
from tests.conftest import run_cli


def test_quick_path_with_the_shipped_bundle(tmp_path):
    data, runs = tmp_path / "quick", tmp_path / "runs"
    # The README's three commands, on a shorter sequence (smooth, fast, a full occlusion, smooth).
    run_cli("gen_data", "n=1", "mode=sequence", "object_set=box", f"out={data}", "progress=false",
            "scene.segments=[[smooth,8],[fast,10],[occlusion,8],[smooth,8]]")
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
