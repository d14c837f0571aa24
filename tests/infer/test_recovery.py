"""Recovery's rounds: every hypothesis refined once, then only the best-scored ``keep`` refined further."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rgbtrack.geometry.rotations import rotation_grid
from rgbtrack.infer.estimator import Observation
from rgbtrack.infer.recovery import Recovery
from rgbtrack.infer.register import Registrar

TARGET = np.array([0.05, -0.02, 0.6])  # where the fake refiner pulls every hypothesis


class _FakeRegistrar:
    """No networks: each iteration moves a hypothesis half way to TARGET; the score is minus the distance to
    TARGET, plus a little for a rotation near the identity's x axis. Records the hypothesis count and
    iterations of each call."""

    def __init__(self):
        self.settings = SimpleNamespace(z_range=(0.2, 2.0))
        self.calls: list[tuple[int, int]] = []

    def grid(self, obj):
        return rotation_grid()

    refine_rounds = Registrar.refine_rounds  # the mechanism under test, on the fake's refine_score

    def refine_score(self, obs, obj, T, iterations):
        self.calls.append((len(T), iterations))
        T = np.array(T)
        for _ in range(iterations):
            T[:, :3, 3] += 0.5 * (TARGET - T[:, :3, 3])
        return T, -np.linalg.norm(T[:, :3, 3] - TARGET, axis=1) + 1e-3 * T[:, 0, 0]


def _obs():
    mask = np.zeros((120, 160), bool)
    mask[50:70, 70:90] = True
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    return Observation(np.zeros((120, 160, 3), np.uint8), K, mask=mask)


def _T_pred():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]
    return T


def test_keep_refines_all_once_then_only_the_best_scored():
    reg = _FakeRegistrar()
    T, score = Recovery(reg, hypotheses=20, iterations=3, margin=0.5, keep=4).recover(_obs(), 0, _T_pred())
    assert reg.calls == [(20, 1), (4, 2)]
    full = _FakeRegistrar()
    T_all, score_all = Recovery(full, hypotheses=20, iterations=3, margin=0.5).recover(_obs(), 0, _T_pred())
    assert full.calls == [(20, 3)]
    # the fake's best hypothesis after one iteration stays the best, so both pick the same pose, refined
    # three times in all
    np.testing.assert_allclose(T, T_all)
    np.testing.assert_allclose(T[:3, 3] - TARGET, (np.array([0.0, 0.0, 0.5]) - TARGET) / 8, atol=1e-3)
    assert score == pytest.approx(score_all)


def test_one_iteration_or_a_bad_keep():
    reg = _FakeRegistrar()
    Recovery(reg, hypotheses=20, iterations=1, margin=0.5, keep=4).recover(_obs(), 0, _T_pred())
    assert reg.calls == [(20, 1)]
    with pytest.raises(ValueError, match="keep >= 1"):
        Recovery(reg, hypotheses=20, iterations=2, margin=0.5, keep=0)
