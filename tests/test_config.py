"""Config: the YAML under rgbtrack/conf is the only place a default lives; values are typed on the way in."""

from __future__ import annotations

import dataclasses

import pytest

from rgbtrack.cli import compose
from rgbtrack.config import build, conf_defaults
from rgbtrack.errors import ConfigError
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.register import RegisterSettings
from rgbtrack.infer.state import LossThresholds
from rgbtrack.infer.tracker import TrackSettings
from rgbtrack.train.augment import AugmentSpec
from rgbtrack.train.build import hypotheses_from_config


@pytest.mark.parametrize("cls, node", [(RegisterSettings, "register"), (TrackSettings, "track"),
                                       (LossThresholds, "thresholds")])
def test_settings_built_without_hydra_have_the_yaml_defaults(cls, node):
    """A class built in plain Python (tests, scripts) and one built from the composed config agree."""
    cfg = compose("track", ["seq=x", "bundle=x", "out=x"])
    from_yaml = build(cls, cfg[node], where=node, **({"input": "zero", "recovery": True} if cls is TrackSettings
                                                      else {}))
    assert cls() == from_yaml
    assert {f.name for f in dataclasses.fields(cls)} >= set(conf_defaults("track.yaml", node))


def test_kalman_defaults_are_the_yaml_node():
    kf = PoseKalman()
    for k, v in conf_defaults("track.yaml", "kalman").items():
        assert getattr(kf, k) == pytest.approx(v), k


@pytest.mark.parametrize("model, trans_scale_p", [("refiner", 1.0), ("scorer", None)])
def test_hypotheses_come_from_the_model_yaml(model, trans_scale_p):
    cfg = compose("train", [f"model={model}"])
    assert hypotheses_from_config(cfg.model.hypotheses).trans_scale_p == trans_scale_p
    # the configs recorded by bundles trained before trans_scale_p still build
    old = {**conf_defaults(f"model/{model}.yaml", "hypotheses"), "trans_scale_random": True}
    old.pop("trans_scale_p", None)
    if model == "refiner":
        assert hypotheses_from_config(old).trans_scale_p == 1.0


def test_build_converts_and_names_the_key():
    cfg = compose("train", ["augment.max_patches=2.0", "augment.blur_sigma=[0.5,1]"])
    spec = build(AugmentSpec, cfg.augment, where="augment")
    assert spec.max_patches == 2 and isinstance(spec.max_patches, int) and spec.blur_sigma == (0.5, 1.0)
    with pytest.raises(ConfigError, match=r"^augment.max_patches: expected an integer, got 2.5$"):
        build(AugmentSpec, {**cfg.augment, "max_patches": 2.5}, where="augment")
    with pytest.raises(ConfigError, match=r"^augment.blur_sigma: expected 2 values, got \[1\]$"):
        build(AugmentSpec, {**cfg.augment, "blur_sigma": [1]}, where="augment")
    with pytest.raises(ConfigError, match=r"^augment.p_colour: unknown key"):
        build(AugmentSpec, {**cfg.augment, "p_colour": 1}, where="augment")
    with pytest.raises(ConfigError, match=r"^register: register z_range must be 0 < z_min < z_max"):
        build(RegisterSettings, {"z_range": [2.0, 1.0]}, where="register")
