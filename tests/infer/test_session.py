"""The public tracker (``rgbtrack.Tracker``) driven frame by frame, as a camera loop would, against the CLI."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import rgbtrack
from rgbtrack.cli import SHIPPED_BUNDLE, compose
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.data.layouts import TrackOutput
from rgbtrack.errors import RgbtrackError
from rgbtrack.infer.pipeline import run
from tests.conftest import FAST_REGISTER

N = 10  # frames: registration and the first smooth stretch


@pytest.fixture(scope="module")
def short_seq(sequence_data, tmp_path_factory):
    """The first N frames of the scene=small box sequence (160x120)."""
    src = sequence_data("small_box") / "sequences" / "000000"
    dst = tmp_path_factory.mktemp("api") / "seq"
    shutil.copytree(src, dst)
    for sub in ("rgb", "depth", "annotated_poses"):
        for f in sorted((dst / sub).iterdir())[N:]:
            f.unlink()
    return DemoSequence(dst)


@pytest.mark.slow
def test_the_python_api_gives_the_clis_poses_frame_by_frame(short_seq, tmp_path):
    out = tmp_path / "cli"
    run(compose("track", [f"seq={short_seq.seq_dir}", f"bundle={SHIPPED_BUNDLE}", f"out={out}", "units=m",
                          "progress=false", *FAST_REGISTER]))
    cli = TrackOutput(out)
    tracker = rgbtrack.Tracker.from_bundle(SHIPPED_BUNDLE, short_seq.mesh_path, short_seq.K, units="m",
                                           overrides=FAST_REGISTER)
    first = tracker.start(short_seq.rgb(0), short_seq.mask(0))
    assert first.state == "tracking" and first.tracked and first.T_cam_obj.shape == (4, 4)
    results = [first, *(tracker.step(short_seq.rgb(i)) for i in range(1, N))]
    for stem, r in zip(short_seq.stems, results, strict=True):
        np.testing.assert_allclose(r.T_cam_obj, cli.read_pose(stem), atol=1e-6)
        assert 0.0 <= r.confidence <= 1.0
    # the same frames as OpenCV gives them (BGR), and grey: converted, not refused
    bgr = rgbtrack.Tracker.from_bundle(SHIPPED_BUNDLE, short_seq.mesh_path, short_seq.K, units="m", order="bgr",
                                       overrides=FAST_REGISTER)
    bgr.start(short_seq.rgb(0)[..., ::-1], short_seq.mask(0) * 255)
    np.testing.assert_allclose(bgr.step(short_seq.rgb(1)[..., ::-1]).T_cam_obj, results[1].T_cam_obj, atol=1e-6)
    assert tracker.step(short_seq.rgb(N - 1)[..., 0]).T_cam_obj.shape == (4, 4)
    with pytest.raises(RgbtrackError, match=r"^frame \d+: expected an 8- or 16-bit grey"):
        tracker.step(short_seq.rgb(1).astype(np.float32))


def test_misuse_is_refused_in_one_line(short_seq, tmp_path):
    with pytest.raises(RgbtrackError, match="no such mesh file"):
        rgbtrack.Tracker.from_bundle(SHIPPED_BUNDLE, tmp_path / "none.obj", short_seq.K)
    tracker = rgbtrack.Tracker.from_bundle(SHIPPED_BUNDLE, short_seq.mesh_path, short_seq.K, units="m")
    with pytest.raises(RgbtrackError, match="step\\(\\) before start\\(\\)"):
        tracker.step(short_seq.rgb(0))
    with pytest.raises(RgbtrackError, match="the mask is"):
        tracker.start(short_seq.rgb(0), np.ones((10, 10), bool))
    with pytest.raises(RgbtrackError, match="K: expected finite"):
        rgbtrack.Tracker(tracker.cfg, tracker.est, np.eye(2))
