"""The tracking run and its output folder: frames keep their names, unreadable frames and interrupted runs
lose nothing, an earlier run's output is never mixed in, scale.json is what eval reads."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest

from rgbtrack.cli import SHIPPED_BUNDLE, compose
from rgbtrack.data.layouts import LayoutError, TrackOutput, read_bop_results
from rgbtrack.eval.sequences import evaluate
from rgbtrack.infer import build, pipeline
from rgbtrack.infer.session import Tracker
from rgbtrack.infer.sources import open_input
from tests.conftest import FAST_REGISTER


@pytest.fixture
def seq(sequence_data, tmp_path):
    """A private copy of the scene=small box sequence (160x120, 44 frames) to change."""
    dst = tmp_path / "seq"
    shutil.copytree(sequence_data("small_box") / "sequences" / "000000", dst)
    return dst


def _cfg(seq, out, *extra):
    return compose("track", [f"seq={seq}", f"bundle={SHIPPED_BUNDLE}", f"out={out}", "units=m", "progress=false",
                             *FAST_REGISTER, *extra])


@pytest.mark.slow
def test_frame_ids_are_the_file_names(seq, tmp_path):
    """A sequence with frame 10 removed: every later pose keeps its own frame's name, in every output."""
    (seq / "rgb" / "000010.png").unlink()
    out = tmp_path / "out"
    pipeline.run(_cfg(seq, out, "mode=no_recovery"))
    stems = sorted(p.stem for p in (seq / "rgb").glob("*.png"))
    o = TrackOutput(out)
    assert sorted(o.pose_stems()) == stems and "000010" not in o.pose_stems() and "000043" in o.pose_stems()
    assert sorted(o.read_states()) == stems
    im_ids = [r.im_id for r in read_bop_results(o.path("bop_results"))]
    assert im_ids == [int(s) for s in stems]
    # eval pairs each pose with its own frame's ground truth: the frames after the gap are as good as before
    ev = evaluate(out, seq)
    e = next(iter(ev.errors.values()))[seq.name]
    assert len(e.frames) == 43 and np.isfinite(e.adds).all()


@pytest.mark.slow
def test_unreadable_frame_is_a_frame_without_observation(seq, tmp_path, caplog):
    """A truncated PNG in the middle: the run goes on, that frame gets the filter's prediction, flagged."""
    for p in sorted((seq / "rgb").glob("*.png"))[10:]:  # the smooth start is enough
        p.unlink()
    bad = seq / "rgb" / "000005.png"
    bad.write_bytes(bad.read_bytes()[:200])
    out = tmp_path / "out"
    with caplog.at_level(logging.WARNING, logger="rgbtrack.track"):
        summary = pipeline.run(_cfg(seq, out))
    assert summary["frames"] == 10 and (out / "summary.json").is_file()
    assert any("000005.png" in r.getMessage() and "no observation" in r.getMessage() for r in caplog.records)
    o = TrackOutput(out)
    assert len(o.pose_stems()) == 10 and o.read_pose("000005") is not None
    rows = (out / "track_log.csv").read_text().splitlines()
    row = next(r for r in rows if r.split(",")[1] == "000005")
    assert row.split(",")[3] == "1", row  # predicted


@pytest.mark.slow
def test_an_interrupted_run_leaves_a_readable_log(seq, tmp_path):
    cfg = _cfg(seq, tmp_path / "out")
    inp = open_input(seq, units="m")
    tracker = Tracker(cfg, build.build_estimator(cfg, inp.objects), inp.K)
    out = TrackOutput.create(tmp_path / "out")

    def stop(i, res, tr):
        if i == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        pipeline.run_sequence(tracker, inp, out, progress=False, on_frame=stop)
    assert len(out.read_states()) == 8 and len(out.pose_stems()) == 8
    assert out.read_summary()["frames"] == 8 and len(read_bop_results(out.path("bop_results"))) == 8


@pytest.mark.slow
def test_out_with_an_earlier_run_is_refused_unless_overwrite(seq, tmp_path):
    out = tmp_path / "out"
    (out / "ob_in_cam").mkdir(parents=True)
    (out / "ob_in_cam" / "999999.txt").write_text("stale")
    with pytest.raises(LayoutError, match="out is not empty.*overwrite=true"):
        pipeline.run(_cfg(seq, out, "mode=no_recovery"))
    pipeline.run(_cfg(seq, out, "mode=no_recovery", "overwrite=true"))
    assert "999999" not in TrackOutput(out).pose_stems() and len(TrackOutput(out).pose_stems()) == 44


@pytest.mark.slow
def test_scale_json_is_what_eval_reads(seq, tmp_path):
    """The tracker's own scale.json (no true scale: it cannot know it) is evaluated, not refused."""
    out = tmp_path / "out"
    pipeline.run(_cfg(seq, out, "mode=no_recovery", "scale.mode=size", "scale.diameter=0.2"))
    rec = TrackOutput(out).read_scale()
    assert rec.mode == "size" and rec.recovered_scale > 0 and rec.true_scale is None
    summary = evaluate(out, seq).metrics()
    scale = next(iter(summary.values()))["sequences"][seq.name]["scale"]
    assert scale["recovered_scale"] == pytest.approx(rec.recovered_scale) and scale["rel_error"] is None


@pytest.mark.slow
def test_paper_mode_is_rgbtrack_as_written(seq, tmp_path):
    """mode=paper: Algorithm 1's binary search, refinement from the last pose, no depth nudge, recovery without
    depth rounds, a plain constant-velocity filter; theta1 measured from the refined pose in every mode. It
    tracks the sequence end to end."""
    # one refine iteration a round and a 3 cm tolerance: Algorithm 1 as it is, in fewer, cheaper rounds
    cfg = _cfg(seq, tmp_path / "out", "mode=paper", "register.iterations=1", "register.tol=0.03")
    inp = open_input(seq, units="m")
    est = build.build_estimator(cfg, inp.objects)
    paper = build.build_tracker(cfg, est, inp.K, inp.first_mask.shape)
    assert paper.registrar.settings.method == "binary_search"
    s = paper.settings
    assert (s.start, s.refiner, s.area_depth, s.coast_z_damping, s.rotation_check_every, s.recovery) == (
        "last", "always", False, 1.0, 0, True)
    assert paper.kf.r_depth_rel is None  # isotropic measurement noise
    default = build.build_tracker(_cfg(seq, tmp_path / "d"), est, inp.K, inp.first_mask.shape)
    assert default.registrar.settings.method == "templates" and default.settings.start == "prediction"
    assert default.settings.coast_z_damping < 1.0
    assert default.settings.area_depth and default.kf.r_depth_rel > 0
    assert s.theta1_ref == default.settings.theta1_ref == "estimate"
    for sub in ("rgb", "depth", "annotated_poses"):  # the first 12 frames: registration and the smooth stretch
        for f in sorted((seq / sub).iterdir())[12:]:
            f.unlink()
    summary = pipeline.run(cfg)
    assert summary["frames"] == 12
    ev = evaluate(tmp_path / "out", seq)
    e = next(iter(ev.errors.values()))[seq.name]
    diameter = est.objects[0].diameter
    assert np.median(e.adds[:8]) < 0.1 * diameter  # the first smooth stretch, registered by binary search
