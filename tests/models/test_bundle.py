"""Bundles: round trip, the export join, and refusal of broken or mismatched files."""

from __future__ import annotations

import pytest
import torch

from rgbtrack.export import join_runs
from rgbtrack.models.bundle import BundleError, ModelEntry, build_net, load_bundle, save_bundle

INPUTS = {"crop_size": 64, "crop_ratio": 1.2, "depth_input": False, "min_depth": 0.001,
          "rot_rep": "axis_angle", "rot_normalizer": 0.349}


def _entry(kind: str, seed: int = 0) -> ModelEntry:
    torch.manual_seed(seed)
    net = {"width": 0.125, "in_channels": 6, "heads": 2, "positions": "2d"}
    if kind == "refiner":
        net["rot_rep"] = "axis_angle"
    model = build_net(kind, net)
    return ModelEntry(kind=kind, net=net, inputs=INPUTS, state_dict=model.state_dict(),
                      provenance={"steps": 3, "data": "x"})


def test_round_trip_keeps_weights_and_settings(tmp_path):
    e = _entry("refiner")
    save_bundle(tmp_path / "b.pt", {"refiner": e})
    back = load_bundle(tmp_path / "b.pt", require=("refiner",))["refiner"]
    assert back.net == e.net and back.inputs == e.inputs and back.provenance == e.provenance
    model = back.build()
    assert not model.training
    for k, v in e.state_dict.items():
        assert torch.equal(model.state_dict()[k], v), k
    # a bundle saved before the positional code was a setting built the 1d code: it loads as such
    old = ModelEntry(kind="refiner", net={k: v for k, v in e.net.items() if k != "positions"}, inputs=INPUTS,
                     state_dict=e.state_dict)
    save_bundle(tmp_path / "old.pt", {"refiner": old})
    assert load_bundle(tmp_path / "old.pt")["refiner"].net["positions"] == "1d"
    # one trained with an option since removed (the validity channel, early fusion) is refused in one line
    for net, inputs in (({**e.net, "in_channels": 7}, {**INPUTS, "validity": True}),
                        ({**e.net, "fusion": "early"}, INPUTS)):
        save_bundle(tmp_path / "removed.pt", {"refiner": ModelEntry("refiner", net, inputs, e.state_dict)})
        with pytest.raises(BundleError, match="removed.pt: .*removed"):
            load_bundle(tmp_path / "removed.pt")


def test_export_joins_a_refiner_run_and_a_scorer_run(tmp_path):
    for kind in ("refiner", "scorer"):
        (tmp_path / kind).mkdir()
        save_bundle(tmp_path / kind / "bundle.pt", {kind: _entry(kind)})
    summary = join_runs(tmp_path / "refiner", tmp_path / "scorer", tmp_path / "joint.pt")
    both = load_bundle(tmp_path / "joint.pt", require=("refiner", "scorer"))
    assert set(both) == {"refiner", "scorer"} and summary["refiner"]["steps"] == 3
    with pytest.raises(BundleError, match="no scorer network"):
        join_runs(tmp_path / "refiner", tmp_path / "refiner", tmp_path / "bad.pt")


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "missing"])
def test_broken_bundle_is_refused_with_one_line(tmp_path, damage):
    path = tmp_path / "b.pt"
    save_bundle(path, {"refiner": _entry("refiner")})
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        # a byte inside the largest tensor's storage: the zip still opens, the checksum does not match
        i = data.index(b"data/") + 4096
        data[i + 100] ^= 0xFF
        path.write_bytes(bytes(data))
    elif damage == "garbage":
        path.write_bytes(b"not a bundle at all")
    else:
        path.unlink()
    with pytest.raises(BundleError) as err:
        load_bundle(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_mismatched_bundles_are_refused(tmp_path):
    path = tmp_path / "b.pt"
    save_bundle(path, {"refiner": _entry("refiner")})
    with pytest.raises(BundleError, match="no scorer"):
        load_bundle(path, require=("scorer",))
    torch.save({"model": {}}, tmp_path / "ckpt.pt")
    with pytest.raises(BundleError, match="not an rgbtrack bundle"):
        load_bundle(tmp_path / "ckpt.pt")
    e = _entry("refiner")
    e.net = {**e.net, "width": 0.25}  # weights of a narrower network
    with pytest.raises(BundleError, match="do not match"):
        e.build()
    with pytest.raises(BundleError, match="holds a refiner"):
        save_bundle(path, {"scorer": _entry("refiner")})
