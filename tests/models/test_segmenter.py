"""The segmenter network: shapes of its input planes and outputs, and its use on a frame."""

from __future__ import annotations

import numpy as np
import torch

from rgbtrack.models.segmenter import (
    PRIOR_NONE,
    Segmenter,
    SegNet,
    network_input,
    prior_channels,
    track_window,
    warp_window,
    window_affine,
)


def test_the_input_holds_a_prior_and_a_flag_per_object():
    rgb = torch.rand(2, 3, 64, 96)
    priors = torch.zeros(2, 2, 64, 96)
    priors[0, 0, 10:20, 10:30] = 1.0
    priors[1, 1] = PRIOR_NONE  # sample 1 has no prior for object 1: detection of it
    x = network_input(rgb, priors, 2)
    assert x.shape == (2, prior_channels(2), 64, 96)
    assert torch.equal(x[:, :3], rgb)
    assert x[0, 3].sum() == 200 and x[0, 4].min() == 1  # object 0: its prior, flagged
    assert x[1, 5].abs().sum() == 0 and x[1, 6].max() == 0  # object 1 of sample 1: no prior, flag off
    detect = network_input(rgb, None, 2)
    assert detect[:, 3:].abs().sum() == 0


def test_logits_come_at_half_the_input_and_probabilities_at_the_frame():
    net = SegNet(n_objects=2, widths=(8, 8, 16, 16, 16)).eval()
    assert net(torch.zeros(1, prior_channels(2), 96, 128)).shape == (1, 2, 48, 64)
    seg = Segmenter(net, {"input_hw": [96, 128], "obj_ids": [1, 2], "names": ["a", "b"], "threshold": 0.5})
    rgb = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    prior = np.zeros((120, 160), bool)
    prior[30:60, 40:90] = True
    p = seg.probabilities(rgb, [prior, None])
    assert p.shape == (2, 120, 160) and p.dtype == np.float32 and 0 <= p.min() <= p.max() <= 1
    assert seg.channel("b") == 1 and seg.channel("c") is None


def test_tracking_segments_the_window_around_the_prior_and_nothing_outside_it():
    net = SegNet(n_objects=1, widths=(8, 8, 16, 16, 16)).eval()
    seg = Segmenter(net, {"input_hw": [96, 128], "crop_scale": 2.0, "obj_ids": [1], "names": ["a"], "threshold": 0.5})
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    prior = np.zeros((480, 640), bool)
    prior[200:240, 300:340] = True  # a 40 px box: the window is 2 x 40 x (4/3) = 107 px wide, 80 px high
    p = seg.track(rgb, prior, 0)
    assert p.shape == (480, 640)
    window = track_window(np.array([300, 200, 339, 239]), (96, 128), 2.0)
    np.testing.assert_allclose(window, [319.5 - 53.33, 219.5 - 40.0, 319.5 + 53.33, 219.5 + 40.0], atol=0.01)
    near = np.zeros((480, 640), bool)  # the window, its edge pixels included
    near[179:261, 265:374] = True
    assert p[~near].max() == 0.0  # nothing is said outside the window
    assert p[182:258, 268:371].min() > 0.0
    A = window_affine(window, (96, 128))
    crop = warp_window(prior.astype(np.uint8), A, (96, 128), nearest=True)
    # the square box is 3/8 of the window's width (the window keeps the 4:3 aspect) and half its height
    assert abs(crop.mean() - 0.375 * 0.5) < 0.02
