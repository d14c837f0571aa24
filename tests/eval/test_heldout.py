"""The held-out protocol: seed pools of data folders and bundles, their relation, the refusal of a column whose
data is not what it claims, the standard sets made with gen_data, the three-column tables."""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from rgbtrack.cli import SHIPPED_BUNDLE
from rgbtrack.data.layouts import GEN_PATHS, read_gen_manifest
from rgbtrack.data.objects import load_dataset_objects
from rgbtrack.data.synth.scenes import SceneConfig
from rgbtrack.eval.heldout import (
    EVAL_SETS,
    NEW,
    OTHER,
    SAME,
    UNKNOWN,
    HeldOutError,
    Pool,
    check_held_out,
    data_pool,
    eval_table,
    gen_args_like,
    make_eval_set,
    relation,
    renderer_backend,
    scene_overrides,
    three_column_table,
    training_pool,
)
from rgbtrack.models.bundle import ModelEntry, save_bundle
from rgbtrack.train.build import provenance
from tests.conftest import compose_config, run_cli

SEED = 7


@pytest.fixture(scope="module")
def gen(tmp_path_factory):
    """A tiny gen_data training folder of seed SEED (2 scenes of 5 images)."""
    out = tmp_path_factory.mktemp("heldout") / "train"
    run_cli("gen_data", "n=10", f"seed={SEED}", "scene=small", "object_set=box", "progress=false", f"out={out}")
    return out


def _bundle(tmp_path: Path, prov: dict) -> Path:
    """A bundle file whose two entries carry ``prov`` (tiny fake weights: only provenance matters here)."""
    sd = {"w": torch.zeros(1)}
    return save_bundle(tmp_path / "b.pt", {k: ModelEntry(k, {}, {}, sd, prov) for k in ("refiner", "scorer")})


def _train_prov(data: Path, seed: int = 0) -> dict:
    """What train.build.run records for a run on ``data`` (the function it calls, on the real folder)."""
    cfg = OmegaConf.create({"data": str(data), "seed": seed, "renderer": {"backend": "mujoco", "args": {}}})
    return provenance(cfg, data, data / "rgbtrack_cache" / "k", 3, [0], [], load_dataset_objects(data))


def test_relation_same_seed_new_seed_other_backend_unknown():
    train = Pool(frozenset({0}), frozenset({"mujoco"}), frozenset({"mujoco"}))
    assert relation(train, Pool(frozenset({0}), frozenset({"pyrender"}))) == SAME  # same seed, any renderer
    assert relation(train, Pool(frozenset({1000}), frozenset({"mujoco"}))) == NEW
    assert relation(train, Pool(frozenset({2000}), frozenset({"pyrender"}))) == OTHER
    # a backend the crops used is no other renderer, even when the training data's was another one
    mixed = Pool(frozenset({0}), frozenset({"pyrender"}), frozenset({"mujoco"}))
    assert relation(mixed, Pool(frozenset({5}), frozenset({"mujoco"}))) == NEW
    assert relation(Pool(crop_renderers=frozenset({"mujoco"})), Pool(frozenset({5}), frozenset({"pyrender"}))) \
        == UNKNOWN
    assert relation(train, None) == UNKNOWN
    # the very training folder is the same pool even without a manifest
    assert relation(Pool(data=frozenset({"/d"})), Pool(data=frozenset({"/d"}))) == SAME
    # a bundle joined from runs on two seeds: either seed is its pool
    assert relation(train.union(Pool(frozenset({3}))), Pool(frozenset({3}), frozenset({"mujoco"}))) == SAME


def test_provenance_records_the_data_manifest_and_the_bundle_gives_its_pool(gen, tmp_path):
    prov = _train_prov(gen)
    assert prov["data_manifest"] == json.loads((gen / GEN_PATHS["manifest"]).read_text())
    assert prov["data_manifest"]["seed"] == SEED
    pool = training_pool(_bundle(tmp_path, prov))
    assert pool.seeds == {SEED} and pool.renderers == {"mujoco"} and pool.crop_renderers == {"mujoco"}
    assert data_pool(gen).seeds == {SEED} and data_pool(gen).mode == "train"
    assert data_pool(tmp_path) is None and read_gen_manifest(tmp_path) is None
    # an external BOP folder (no manifest): recorded as None, its pool unknown
    ext = tmp_path / "ext"
    shutil.copytree(gen, ext)
    (ext / GEN_PATHS["manifest"]).unlink()
    assert _train_prov(ext)["data_manifest"] is None
    (tmp_path / "x").mkdir()
    assert training_pool(_bundle(tmp_path / "x", _train_prov(ext))).seeds == frozenset()


def test_older_bundles_fall_back_to_the_data_folder_then_the_config_seed(gen, tmp_path, caplog):
    prov = _train_prov(gen, seed=3)
    del prov["data_manifest"]  # a bundle written before provenance had it
    assert training_pool(_bundle(tmp_path, prov)).seeds == {SEED}  # the folder's manifest, not the config's seed
    prov["data"] = prov["config"]["data"] = str(tmp_path / "gone")
    with caplog.at_level(logging.WARNING, "rgbtrack.eval.heldout"):
        pool = training_pool(_bundle(tmp_path, prov))
    assert pool.seeds == {3} and "assumed" in pool.source and "assuming" in caplog.text
    del prov["config"]["seed"]
    assert training_pool(_bundle(tmp_path, prov)).seeds == frozenset()


def test_the_shipped_bundle_is_seed_0(caplog):
    with caplog.at_level(logging.WARNING, "rgbtrack.eval.heldout"):
        pool = training_pool(SHIPPED_BUNDLE)
    assert pool.seeds == {0} and pool.crop_renderers == {"mujoco"}


def test_check_held_out_refuses_a_new_pool_claim_on_the_training_seed(gen, tmp_path):
    bundle = _bundle(tmp_path, _train_prov(gen))
    assert check_held_out(bundle, gen, "same_pool") == SAME
    with pytest.raises(HeldOutError, match="is the same pool of the bundle's training data.*not the new pool"):
        check_held_out(bundle, gen, "new_pool")
    with pytest.raises(HeldOutError, match="unknown held-out relation"):
        check_held_out(bundle, gen, "fresh")
    assert check_held_out(bundle, tmp_path, "new pool") == UNKNOWN  # no manifest: warned, not refused


def test_make_eval_set_makes_the_new_pool_and_refuses_an_other_renderer_that_is_not(gen, tmp_path):
    train = data_pool(gen)
    args = gen_args_like(train.manifest)
    d = make_eval_set("new_pool", train, tmp_path, mode="train", n=2, gen_args=args)
    assert (d.seed, d.renderer, d.relation) == (SEED + 1000, "mujoco", NEW)
    assert d.header == f"new pool (seed {SEED + 1000}, mujoco)"
    m = read_gen_manifest(d.path)
    assert m["seed"] == SEED + 1000 and {k: m[k] for k in ("objects", "units", "scene")} == \
        {k: train.manifest[k] for k in ("objects", "units", "scene")}
    with pytest.raises(HeldOutError, match="would be the new pool .* not the other renderer"):
        make_eval_set("other_renderer", train, tmp_path, mode="train", n=1, gen_args=args, renderer="mujoco")
    # a folder whose manifest says otherwise is refused after gen_data (here: the same seed, faked)
    m["seed"] = SEED
    (d.path / GEN_PATHS["manifest"]).write_text(json.dumps(m))
    with pytest.raises(HeldOutError, match="is the same pool .* not the new pool"):
        check_held_out(train, d.path, "new_pool")
    assert renderer_backend("pyrender_hq") == "pyrender"
    assert EVAL_SETS["other_renderer"].renderer == "pyrender_hq"


def test_scene_overrides_reproduce_a_manifests_scene():
    near = compose_config("gen_data", ["scene=near"]).scene
    want = asdict(SceneConfig.from_config(near, width=320))
    over = scene_overrides(want)
    assert over[:2] == ["scene=near", "scene.width=320"]
    got = asdict(SceneConfig.from_config(compose_config("gen_data", over).scene))
    assert json.loads(json.dumps(got)) == json.loads(json.dumps(want))


def test_three_column_tables(tmp_path, gen):
    t = three_column_table({"rgbtrack": {"same_pool": 0.61, "new_pool": 0.5, "other_renderer": 0.25},
                            "untrained": {"new_pool": 0.01}}, "ADD-S AUC", {"new_pool": "new pool (seed 1000)"})
    assert t.splitlines() == ["| ADD-S AUC | same pool | new pool (seed 1000) | other renderer |", "|---|---|---|---|",
                              "| rgbtrack | 0.610 | 0.500 | 0.250 |", "| untrained | - | 0.010 | - |"]
    with pytest.raises(HeldOutError):
        three_column_table({"a": {"seed 0": 1.0}}, "x")
    ev = tmp_path / "eval"
    ev.mkdir()
    (ev / "metrics.json").write_text(json.dumps({"settings": {"gt": str(gen)}, "methods": {
        "demo": {"overall": {"adds_auc": 0.4}}, "shipped": {"overall": {"adds_auc": 0.3}}}}))
    assert eval_table({"new_pool": ev}).splitlines() == [
        f"| adds_auc | new pool (seed {SEED}, mujoco) |", "|---|---|", "| demo | 0.400 |", "| shipped | 0.300 |"]


@pytest.mark.slow
def test_a_real_training_run_records_its_pool(gen, tmp_path):
    """python -m rgbtrack.train (2 tiny steps) writes the data's manifest into its bundle."""
    run_cli("train", "model=refiner", f"data={gen}", f"out={tmp_path / 'run'}", "train.max_steps=2",
            "train.batch_size=2", "size.width=0.125", "size.crop_size=64", "cache.per_instance=1",
            "cache.val_instances=2", "progress=false", "train.val_every=1000", "train.image_every=1000",
            "train.warmup_steps=1")
    pool = training_pool(tmp_path / "run")
    assert pool.seeds == {SEED} and pool.source == "the refiner's recorded data_manifest"
    with pytest.raises(HeldOutError, match="not the new pool"):
        check_held_out(tmp_path / "run", gen, "new_pool")
