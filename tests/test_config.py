"""Config: the YAML under rgbtrack/conf is the only place a default lives; values are typed on the way in."""

from __future__ import annotations

import dataclasses

import pytest

from rgbtrack.cli import compose
from rgbtrack.config import build, conf_defaults
from rgbtrack.errors import ConfigError
from rgbtrack.infer.contour import ContourSettings
from rgbtrack.infer.features import FeatureSettings
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.register import RegisterSettings
from rgbtrack.infer.state import LossThresholds
from rgbtrack.infer.tracker import TrackSettings
from rgbtrack.train.augment import AugmentSpec
from rgbtrack.train.build import hypotheses_from_config


@pytest.mark.parametrize("cls", [RegisterSettings, TrackSettings, LossThresholds, ContourSettings, FeatureSettings])
def test_settings_have_no_python_defaults_and_are_built_from_their_yaml_node(cls):
    """One rule for defaults: a settings class declares no default of its own; from_config() reads its YAML
    node, and the composed config (mode included) builds the same object."""
    assert all(f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
               for f in dataclasses.fields(cls) if f.init), cls
    node = cls.CONF[1]
    cfg = compose("track", ["seq=x", "bundle=x", "out=x"])
    assert cls.from_config() == cls.from_config(cfg[node])
    assert {f.name for f in dataclasses.fields(cls) if f.init} == set(conf_defaults("track.yaml", node))


def test_the_paper_mode_is_a_yaml_file_of_changes():
    paper = compose("track", ["mode=paper"])
    assert TrackSettings.from_config(paper.track).start == "last"
    assert RegisterSettings.from_config(paper.register).method == "binary_search"
    assert compose("track", ["mode=paper", "track.start=prediction"]).track.start == "prediction"  # the CLI wins
    assert compose("gen_data", ["mode=sequence"]).mode == "sequence"  # gen_data's mode= stays a value


def test_kalman_defaults_are_the_yaml_node():
    kf = PoseKalman.from_config()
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
        RegisterSettings.from_config({"z_range": [2.0, 1.0]})
