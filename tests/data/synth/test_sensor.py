"""The camera response gen_data gives sequence frames: motion blur of the moving object, white balance,
gamma and noise."""

from __future__ import annotations

import numpy as np

from rgbtrack.data.synth.sensor import Sensor, apply_sensor, motion_blur, sample_sensor


def _frame():
    rgb = np.full((60, 80, 3), 40, np.uint8)
    mask = np.zeros((60, 80), bool)
    mask[20:40, 30:50] = True
    rgb[mask] = 220
    return rgb, mask


def test_motion_blur_smears_the_object_along_its_velocity_only():
    rgb, mask = _frame()
    out = motion_blur(rgb, mask, np.array([10.0, 0.0]), exposure=1.0)
    row = out[30, :, 0].astype(int)
    assert 40 < row[27] < 220 and 40 < row[52] < 220  # smeared left and right of the box ...
    assert (out[10, :] == rgb[10, :]).all() and (out[:, 5] == rgb[:, 5]).all()  # ... not above it or far away
    assert (np.abs(out[30, 40].astype(int) - 220) <= 1).all()  # the middle of the box keeps its colour
    assert (motion_blur(rgb, mask, np.array([0.3, 0.0]), 1.0) == rgb).all()  # under a pixel: unchanged


def test_sensor_response_is_deterministic_and_bounded():
    rgb, _ = _frame()
    s = sample_sensor(np.random.default_rng(0), (0.0, 0.5), (2.0, 4.0), 0.1, (0.8, 1.2))
    assert max(s.gains) == 1.0 and 0.8 <= s.gamma <= 1.2 and 2.0 <= s.noise_std <= 4.0
    a = apply_sensor(rgb, s, np.random.default_rng(1))
    b = apply_sensor(rgb, s, np.random.default_rng(1))
    assert (a == b).all() and a.dtype == np.uint8 and not (a == rgb).all()
    # a blue cast: gains (0.8, 0.9, 1.0), no noise, gamma 1
    tint = apply_sensor(rgb, Sensor(0.0, 0.0, (0.8, 0.9, 1.0), 1.0), np.random.default_rng(0))
    assert tint[0, 0, 0] < tint[0, 0, 1] < tint[0, 0, 2] == 40
