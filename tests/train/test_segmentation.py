"""The segmenter's training: priors that need correcting, occluders cut out of the target, real steps on a
tiny gen_data folder that lower the loss and resume, a bundle that exports."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rgbtrack.export import join_runs
from rgbtrack.models.bundle import load_bundle
from rgbtrack.train.augment import background_banks
from rgbtrack.train.segmentation import OccluderSpec, PriorSpec, _occlude, training_priors
from tests.conftest import run_cli
from tests.train.test_train import _scalars

SPEC = PriorSpec(p_none=0.0, p_amodal=0.0, shift=0.15, scale=0.1, morph_px=3, p_cut=0.0, p_wrong=0.0)


def _square(h=96, w=128):
    m = np.zeros((h, w), bool)
    m[30:60, 40:80] = True
    return m


def test_priors_are_the_target_moved_and_reshaped_not_copied():
    masks = np.stack([_square()] * 200)[:, None]
    priors = training_priors(masks, SPEC, np.random.default_rng(0))
    ious = [np.logical_and(p[0] > 0.5, m[0]).sum() / np.logical_or(p[0] > 0.5, m[0]).sum()
            for p, m in zip(priors, masks, strict=True)]
    assert 0.4 < np.median(ious) < 0.95  # near the object, rarely exact
    assert np.mean(np.array(ious) > 0.99) < 0.1


def test_no_prior_and_wrong_priors_are_drawn_as_asked():
    masks = np.stack([_square()] * 200)[:, None]
    none = training_priors(masks, PriorSpec(1.0, 0.0, 0.1, 0.1, 2, 0.0, 0.0), np.random.default_rng(1))
    assert np.isnan(none).all()
    wrong = training_priors(masks, PriorSpec(0.0, 0.0, 0.0, 0.0, 0, 0.0, 1.0), np.random.default_rng(2))
    overlap = [np.logical_and(p[0] > 0.5, m[0]).mean() / m[0].mean() for p, m in zip(wrong, masks, strict=True)]
    assert np.median(overlap) < 0.5  # mostly somewhere else
    empty = training_priors(np.zeros((20, 1, 96, 128), bool), SPEC, np.random.default_rng(3))
    # an unseen object's prior is where it "was": a blob somewhere (a small one may erode away)
    assert np.mean([p.sum() > 0 for p in empty]) > 0.8


def test_occluders_hide_the_object_and_leave_the_target():
    rgb = torch.full((64, 3, 96, 128), 0.5)
    masks = torch.from_numpy(np.stack([_square()] * 64)[:, None].copy())
    before = masks.clone()
    _occlude(rgb, masks, OccluderSpec(p=1.0, max_count=2, size=(0.3, 0.6), p_absent=0.0), np.random.default_rng(0),
             background_banks(96, 128, 8))
    hidden = before & ~masks
    assert hidden.any() and not (masks & ~before).any()
    changed = (rgb != 0.5).any(1, keepdim=True)
    assert changed[hidden].all()  # every pixel taken out of the target was painted over
    absent = torch.from_numpy(np.stack([_square()] * 8)[:, None].copy())
    _occlude(torch.zeros(8, 3, 96, 128), absent, OccluderSpec(0.0, 1, (0.2, 0.4), 1.0), np.random.default_rng(1),
             background_banks(96, 128, 8))
    assert not absent.any()


SEG = ["model=segmenter", "model.input_hw=[96,128]", "model.widths=[8,16,16,24,24]", "model.val_frames=8",
       "train.batch_size=8", "train.lr=5e-3", "train.warmup_steps=5", "train.log_every=1", "train.val_every=1000",
       "train.image_every=1000", "progress=false"]


@pytest.fixture(scope="module")
def seg_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("seg")
    data = root / "gen"
    run_cli("gen_data", "n=30", f"out={data}", "scene=small", "object_set=box", "progress=false")
    proc = run_cli("train", f"data={data}", f"out={root / 'run'}", "train.max_steps=100", *SEG)
    return data, root / "run", json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_segmenter_training_lowers_the_loss_and_ends_with_a_bundle(seg_run):
    _, run, res = seg_run
    loss = _scalars(run, "train/loss")
    assert len(loss) == 100 and loss[-10:].mean() < 0.8 * loss[:10].mean(), loss
    entry = load_bundle(run / "bundle.pt", require=("segmenter",))["segmenter"]
    assert entry.inputs["input_hw"] == [96, 128] and entry.inputs["obj_ids"] == [1]
    assert entry.provenance["samples_seen"] == 100 * 8 and "iou" in res["last_val"]


@pytest.mark.slow
def test_segmenter_run_resumes_where_it_stopped(seg_run, tmp_path):
    data, run, _ = seg_run
    proc = run_cli("train", f"data={data}", f"out={run}", "train.max_steps=110", *SEG)
    assert json.loads(proc.stdout.strip().splitlines()[-1])["step"] == 110
    assert "resumed at step 100" in proc.stderr
    assert len(_scalars(run, "train/loss")) == 110  # every step logged once, none lost or repeated


@pytest.mark.slow
def test_export_takes_the_segmenter_into_the_bundle(seg_run, tmp_path):
    from rgbtrack.cli import SHIPPED_BUNDLE

    _, run, _ = seg_run
    out = join_runs(SHIPPED_BUNDLE, SHIPPED_BUNDLE, tmp_path / "b.pt", segmenter=run)
    assert set(load_bundle(out["out"])) == {"refiner", "scorer", "segmenter"}
