"""Training: real steps on a tiny gen_data folder lower the loss, resume exactly, run under DDP (gloo)."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.objects import load_dataset_objects
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.pose_error import adds
from rgbtrack.geometry.se3 import rotation_angle
from rgbtrack.models.bundle import build_net, load_bundle, weights_digest
from rgbtrack.models.inputs import IN_CHANNELS
from rgbtrack.models.precision import resolve_precision
from rgbtrack.models.predictors import CropTarget, PoseRefiner
from rgbtrack.render import make_renderer
from rgbtrack.train.build import task_from_config
from rgbtrack.train.loop import Hardware, Hook, LoopSettings, Trainer, init_distributed
from rgbtrack.train.samples import load_cache
from rgbtrack.train.tasks import make_batch
from tests.conftest import REPO, compose_config, refused, run_cli

TINY = ["size.width=0.125", "size.crop_size=64", "cache.per_instance=1", "cache.val_instances=4",
        "progress=false", "train.val_every=1000", "train.image_every=1000", "train.log_every=1", "train.warmup_steps=5"]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "gen"
    run_cli("gen_data", "n=30", f"out={out}", "scene=small", "object_set=box", "progress=false")
    return out


def _scalars(run_dir: Path, tag: str) -> np.ndarray:
    acc = EventAccumulator(str(run_dir / "tb"))
    acc.Reload()
    return np.array([e.value for e in acc.Scalars(tag)])


def _result(proc) -> dict:
    return json.loads(proc.stdout.strip().splitlines()[-1])


RUNS = {"refiner": (8, "train/loss"), "scorer": (12, "train/hinge")}
# The refiner runs here train the regression head (the paper's): at this size and length it learns to move
# poses. The default flow head does not yet: after 40 steps it left held-out poses as they were (no confidence
# reached its solve's 0.9), after 300 it moved its own training pairs away (ADD-S 29 mm from 8). Its pose gains
# take the CPU schedule's thousands of steps (docs/training.md#the-flow-head-modelheadflow); test_flow_head.py
# checks that its end-point error falls.
REGRESSION = "model.head=regression"
MEMORISE_STEPS = 300  # enough for the tiny regression refiner to learn its ~30 pairs


@pytest.fixture(scope="module")
def tiny_runs(tiny_data, tmp_path_factory):
    """A refiner run and a scorer run of 40 steps on the tiny data: {kind: (run dir, printed result)}."""
    root = tmp_path_factory.mktemp("runs")
    runs = {}
    for kind, (batch, _) in RUNS.items():
        head = [REGRESSION] if kind == "refiner" else []
        proc = run_cli("train", f"model={kind}", *head, f"data={tiny_data}", f"out={root / kind}", "train.max_steps=40",
                       f"train.batch_size={batch}", "train.lr=2e-3", *TINY)
        runs[kind] = (root / kind, _result(proc))
    return runs


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(RUNS))
def test_training_lowers_the_loss_and_ends_with_a_bundle(tiny_runs, kind):
    out, res = tiny_runs[kind]
    batch, tag = RUNS[kind]
    loss = _scalars(out, tag)
    assert len(loss) == 40
    assert loss[-8:].mean() < 0.7 * loss[:8].mean(), loss
    entry = load_bundle(out / "bundle.pt", require=(kind,))[kind]
    assert entry.provenance["steps"] == 40 and entry.provenance["samples_seen"] == 40 * batch
    assert res["last_val"] and entry.provenance["last_val"] == res["last_val"]
    assert len(_scalars(out, "train/lr")) == 40
    acc = EventAccumulator(str(out / "tb"))
    acc.Reload()
    images = acc.Tags()["images"]
    assert "crops/rendered_A_top_observed_B_bottom" in images
    assert kind == "scorer" or "val/before_after" in images


@pytest.mark.slow
def test_trained_refiner_beats_untrained_weights_on_held_out_frames(tiny_runs, tiny_data, tmp_path):
    bundle = tmp_path / "both.pt"
    run_cli("export", f"refiner={tiny_runs['refiner'][0]}", f"scorer={tiny_runs['scorer'][0]}", f"out={bundle}")
    proc = subprocess.run([sys.executable, "scripts/train_results.py", f"bundle={bundle}", f"data={tiny_data}",
                           "n_refine=8", "n_score=0", "sets=same_pool,new_pool", "n_heldout=10",
                           f"heldout={tmp_path / 'heldout'}", f"out={tmp_path / 'res.json'}"],
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((tmp_path / "res.json").read_text())
    for key in ("same_pool", "new_pool"):  # the training seed's held-out scenes, and another seed's
        ref = res["sets"][key]["refiner"]
        assert ref["trained"]["adds_ratio"] < 0.5 * ref["untrained"]["adds_ratio"], (key, ref)
    bins = res["sets"]["same_pool"]["refiner_by_distance"]
    assert sum(b["cases"] for b in bins) == res["sets"]["same_pool"]["cases"] > 0  # each case in one bin


@pytest.mark.slow
def test_trained_refiner_beats_doing_nothing_on_the_pairs_it_learnt(tiny_data, tmp_path):
    """A (regression) refiner that returns its input (or moves poses the wrong way) fails: trained long enough
    to learn its few pairs, on those pairs re-rendered live as inference renders them, one iteration leaves under
    0.8 of the start's ADD-S, with rotation and translation errors both smaller. Not asserted: iterations 2
    and 3, whose inputs the network never saw (it memorises its pairs: from 0.28 of the start after one
    iteration it went to 1.5 after three), and held-out frames, where no run this small beats the
    identity (docs/training.md)."""
    run_cli("train", REGRESSION, f"data={tiny_data}", f"out={tmp_path / 'r'}", f"train.max_steps={MEMORISE_STEPS}",
            "train.batch_size=8", "train.lr=2e-3", *TINY)
    entry = load_bundle(tmp_path / "r", require=("refiner",))["refiner"]
    spec = json.loads((tiny_data / "rgbtrack_cache" / entry.provenance["cache"] / "meta.json").read_text())["spec"]
    cache = load_cache(tiny_data / "rgbtrack_cache" / entry.provenance["cache"])
    objects = load_dataset_objects(tiny_data)
    renderer = make_renderer(spec["renderer"], **dict(spec["renderer_args"]))
    renderer.set_meshes(objects.meshes)
    ref = PoseRefiner(entry.build(), renderer, entry.inputs)
    ds = BopDataset(tiny_data)
    errs = []  # rows x (iterations 0, 1) x (ADD-S, rotation, translation errors)
    for r in range(len(cache["T_hyp"])):
        scene_id, im_id, gt_id = (int(v) for v in cache["ids"][r])
        f = ds.read_frame(scene_id, im_id)
        obj = objects[int(cache["obj_id"][r])]
        T0 = cache["T_hyp"][r].astype(np.float64)
        target = CropTarget(f.rgb, f.camera.K, None, objects.index(int(cache["obj_id"][r])), obj.radius, T0)
        T1 = ref.refine([target], 1)[0]
        T_gt = cache["T_gt"][r, 0].astype(np.float64)
        pts = obj.model_points()
        errs.append([(adds(T[0, :3, :3], T[0, :3, 3], T_gt[:3, :3], T_gt[:3, 3], pts),
                      rotation_angle(T[0, :3, :3], T_gt[:3, :3]), np.linalg.norm(T[0, :3, 3] - T_gt[:3, 3]))
                     for T in (T0, T1)])
    e = np.array(errs).mean(0)  # (2 iterations, 3 errors)
    assert e[1, 0] < 0.8 * e[0, 0] and (e[1, 1:] < e[0, 1:]).all(), e


def _trainer(tiny_data, run_dir, steps, with_depth=False, hooks=None, **loop):
    """A Trainer on the tiny data's refiner cache."""
    cfg = compose_config("train", [f"data={tiny_data}", *TINY, f"train.max_steps={steps}", "train.batch_size=4"])
    objects = load_dataset_objects(tiny_data)
    task, net, hyp = task_from_config(cfg, objects)

    def refiner_caches():
        metas = sorted((tiny_data / "rgbtrack_cache").glob("*/meta.json"))
        return [p.parent for p in metas if (sp := json.loads(p.read_text())["spec"])["hypotheses"]["group_size"] == 1
                and sp["with_depth"] == with_depth]

    if not refiner_caches():  # a one-step run renders it
        run_cli("train", f"data={tiny_data}", f"out={run_dir}-cache", f"model.depth_input={with_depth}",
                "train.max_steps=1", "train.batch_size=4", *TINY)
    cache_dir = refiner_caches()[0]
    loop = LoopSettings.from_config(**{"max_steps": steps, "batch_size": 4, "lr": 1e-3, "warmup_steps": 2,
                                       "ckpt_every": 3, "log_every": 1, "val_every": 100, "image_every": 100, **loop})
    return Trainer(task, net, load_cache(cache_dir), run_dir, loop, Hardware.from_config(precision="fp32"), None, 0,
                   progress=False, hooks=hooks)


def test_a_hook_sees_the_run_begin_every_step_and_its_end(tiny_data, tmp_path):
    class Record(Hook):
        def __init__(self):
            self.calls = []

        def before_train(self, trainer):
            self.calls.append(("begin", trainer.step))

        def after_step(self, trainer, logs):
            self.calls.append(("step", trainer.step, "loss" in logs))

        def after_train(self, trainer):
            self.calls.append(("end", trainer.step))

    hook = Record()
    _trainer(tiny_data, tmp_path / "h", 3, hooks=[hook]).fit()
    assert hook.calls == [("begin", 0), ("step", 1, True), ("step", 2, True), ("step", 3, True), ("end", 3)]
    # a checkpoint holds tensors and plain values only: it loads without running code from the file
    state = torch.load(tmp_path / "h" / "checkpoints" / "last.pt", weights_only=True)
    assert state["step"] == 3 and state["kind"] == "refiner"


def test_resume_continues_bit_for_bit(tiny_data, tmp_path):
    straight = _trainer(tiny_data, tmp_path / "a", 6)
    for _ in range(6):
        straight.train_step()
    first = _trainer(tiny_data, tmp_path / "b", 6)
    for _ in range(3):
        first.train_step()
    first.save_checkpoint()
    del first
    second = _trainer(tiny_data, tmp_path / "b", 6)
    assert second.resume() and second.step == 3
    for _ in range(3):
        second.train_step()
    for k, v in straight.model.state_dict().items():
        assert torch.equal(v, second.model.state_dict()[k]), k
    sa, sb = straight.opt.state_dict()["state"], second.opt.state_dict()["state"]
    assert all(torch.equal(sa[i]["exp_avg"], sb[i]["exp_avg"]) for i in sa)


def _killed_at(trainer, step, monkeypatch):
    """Make ``trainer.fit()`` die (KeyboardInterrupt, like a kill) when it starts step ``step``."""
    real = trainer.train_step

    def train_step():
        if trainer.step == step:
            raise KeyboardInterrupt
        return real()

    monkeypatch.setattr(trainer, "train_step", train_step)


@pytest.mark.parametrize("ckpt_minutes", [1e-9, 0.0])
def test_run_killed_before_ckpt_every_resumes_from_its_wall_time_checkpoint(tiny_data, tmp_path, monkeypatch,
                                                                            caplog, ckpt_minutes):
    # ckpt_every is never reached; a (tiny) ckpt_minutes checkpoints after every step, 0 turns that off.
    run_dir = tmp_path / "r"
    first = _trainer(tiny_data, run_dir, 6, ckpt_every=1000, ckpt_minutes=ckpt_minutes)
    _killed_at(first, 3, monkeypatch)
    with caplog.at_level(logging.INFO, logger="rgbtrack.train.loop"), pytest.raises(KeyboardInterrupt):
        first.fit()
    assert f"no checkpoint in {run_dir / 'checkpoints'}: starting from step 0" in caplog.text
    assert (run_dir / "checkpoints" / "last.pt").is_file() == (ckpt_minutes > 0)
    if not ckpt_minutes:
        return
    caplog.clear()
    second = _trainer(tiny_data, run_dir, 6, ckpt_every=1000, ckpt_minutes=ckpt_minutes)
    with caplog.at_level(logging.INFO, logger="rgbtrack.train.loop"):
        assert second.fit()["step"] == 6
    assert "resumed at step 3" in caplog.text and "no checkpoint" not in caplog.text
    assert load_bundle(run_dir / "bundle.pt")["refiner"].provenance["steps"] == 6


def test_threads_default_to_the_cores_or_omp_num_threads(monkeypatch):
    """trainer.threads=null: all the cores, or OMP_NUM_THREADS where set (a parallel test run's 1 per worker)."""
    before = torch.get_num_threads()
    try:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
        assert init_distributed(Hardware.from_config()).threads == os.cpu_count()
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        assert init_distributed(Hardware.from_config()).threads == 1 and torch.get_num_threads() == 1
        assert init_distributed(Hardware.from_config(threads=2)).threads == 2  # an explicit value wins
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("trainer", ["cpu", "gpu", "ddp"])
def test_loop_and_hardware_settings_are_built_from_their_yaml_node_only(trainer):
    # one rule for defaults: no Python default of their own; the YAML node (what users see) has a key per field
    for cls in (LoopSettings, Hardware):
        assert all(f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                   for f in dataclasses.fields(cls)), cls
    cfg = compose_config("train", [f"trainer={trainer}"])
    assert set(cfg.train) == {f.name for f in dataclasses.fields(LoopSettings)}
    assert set(cfg.trainer) == {f.name for f in dataclasses.fields(Hardware)}
    assert LoopSettings.from_config(cfg.train) == LoopSettings.from_config()
    hw = Hardware.from_config(cfg.trainer)
    assert (hw.device, hw.distributed) == (cfg.trainer.device, cfg.trainer.distributed)
    if trainer == "cpu":
        assert hw == Hardware.from_config()
    with pytest.raises(RgbtrackError, match=r"^trainer.threads: expected an integer, got 'many'"):
        Hardware.from_config(cfg.trainer, threads="many")
    with pytest.raises(RgbtrackError, match=r"^train.max_step: unknown key"):
        LoopSettings.from_config(cfg.train, max_step=3)


@pytest.mark.slow
def test_cli_resumes_a_run_and_refuses_a_run_of_another_kind(tiny_data, tmp_path):
    out = tmp_path / "r"
    args = (f"data={tiny_data}", f"out={out}", "train.batch_size=4", *TINY)
    proc = run_cli("train", "train.max_steps=3", *args)  # logs go to stderr, stdout holds the result
    assert f"no checkpoint in {out / 'checkpoints'}: starting from step 0" in proc.stderr
    proc = run_cli("train", "train.max_steps=5", *args)
    assert "resumed at step 3" in proc.stderr and "no checkpoint" not in proc.stderr
    assert load_bundle(out / "bundle.pt")["refiner"].provenance["steps"] == 5
    assert "holds a refiner run" in refused("train", "model=scorer", "train.max_steps=2", *args)
    (out / "checkpoints" / "last.pt").write_bytes(b"\0" * 100)
    assert "not a checkpoint this version loads" in refused("train", "train.max_steps=9", *args)


@pytest.mark.slow
def test_missing_data_is_one_line_error(tmp_path):
    assert "data folder not found" in refused("train", f"data={tmp_path / 'nope'}", f"out={tmp_path / 'r'}")


@pytest.mark.slow
def test_bad_loss_norm_is_one_line_error_before_any_work(tiny_data, tmp_path):
    assert "model.loss.norm" in refused("train", f"data={tiny_data}", f"out={tmp_path / 'r'}", "model.loss.norm=huber")


def test_gaussian_starts_train_from_the_cli(tiny_data, tmp_path):
    """The regression head (the paper's refiner) with MegaPose's Gaussian starts
    (model.hypotheses.distribution=gaussian) runs end to end: the loss's two parts are logged and the bundle
    records how much of the cache was seen. The removed options (point-matching loss, validity channel, early
    fusion) and an unknown head are refused in one line, before any work."""
    out = tmp_path / "r"
    run_cli("train", f"data={tiny_data}", f"out={out}", REGRESSION,
            "model.hypotheses.distribution=gaussian", "train.max_steps=4", "train.batch_size=4", *TINY)
    for part in ("trans", "rot"):
        assert len(_scalars(out, f"train/{part}")) == 4
    entry = load_bundle(out / "bundle.pt", require=("refiner",))["refiner"]
    assert entry.inputs["crop_size"] == 64 and "fusion" not in entry.net
    distinct = entry.provenance["distinct_pairs_seen"]  # of the 4 steps x 4 rows drawn
    assert 0 < distinct <= 16 and entry.provenance["uses_per_pair"] == pytest.approx(16 / distinct)
    for bad_key, says in (("model.loss.kind=points", "model.loss.kind"), ("+model.validity=true", "model.validity"),
                          ("+model.fusion=early", "model.fusion"), ("model.head=mlp", "model.head")):
        stderr = refused("train", f"data={tiny_data}", f"out={tmp_path / 'b'}", bad_key)
        assert says in stderr and "cache" not in stderr  # refused before any work


def test_init_starts_a_run_from_another_runs_weights(tiny_data, tmp_path):
    first = tmp_path / "first"
    run_cli("train", f"data={tiny_data}", f"out={first}", "train.max_steps=3", "train.batch_size=4", *TINY)
    # lr 0: the fine-tuned run's weights stay those it started from (BatchNorm statistics still move)
    tuned = tmp_path / "tuned"
    run_cli("train", f"data={tiny_data}", f"out={tuned}", f"init={first}", "train.max_steps=2", "train.lr=0",
            "train.batch_size=4", *TINY)
    a = load_bundle(first / "bundle.pt", require=("refiner",))["refiner"]
    b = load_bundle(tuned / "bundle.pt", require=("refiner",))["refiner"]
    assert b.provenance["init"] == str(first)
    weights = [k for k in a.state_dict if k.endswith("weight")]
    assert weights and all(torch.equal(a.state_dict[k], b.state_dict[k]) for k in weights)
    bad = refused("train", f"data={tiny_data}", f"out={tmp_path / 'bad'}", f"init={first}", "size.width=0.25",
                  "train.max_steps=1", *TINY[1:])
    assert "init=" in bad and "network" in bad
    assert "not found" in refused("train", f"data={tiny_data}", f"out={tmp_path / 'm'}", f"init={tmp_path / 'none.pt'}",
                                  "train.max_steps=1", *TINY)


@pytest.mark.parametrize("source", ["grid", "templates"])
def test_scorer_trains_on_groups_its_refiner_refined(tiny_runs, tiny_data, tmp_path, source):
    """model.hypotheses.source=grid|templates: the cache's groups are registration's hypotheses (grid
    rotations at a trial depth, or the template matcher's candidates and depth negatives) refined by
    model.refiner (whose weights name the cache), labelled by rotation and translation error."""
    ref_dir = tiny_runs["refiner"][0]
    out = tmp_path / source
    grid = ["model=scorer", f"model.hypotheses.source={source}", "model.hypotheses.group_size=8"]
    run_cli("train", *grid, f"model.refiner={ref_dir}", f"data={tiny_data}", f"out={out}", "train.max_steps=3",
            "train.batch_size=16", "train.val_every=3", *TINY)
    entry = load_bundle(out / "bundle.pt", require=("scorer",))["scorer"]
    assert {"top1_within_deg", "oracle"} <= set(entry.provenance["last_val"])
    (meta,) = (p for p in (tiny_data / "rgbtrack_cache").glob("*/meta.json")
               if json.loads(p.read_text())["spec"]["hypotheses"]["source"] == source)
    refiner = load_bundle(ref_dir, require=("refiner",))["refiner"]
    assert json.loads(meta.read_text())["spec"]["refiner"] == weights_digest(refiner.state_dict)
    cache = load_cache(meta.parent)
    T_hyp, T_gt = cache["T_hyp"].astype(np.float64), cache["T_gt"].astype(np.float64)
    # T_gt is each hypothesis' nearest symmetric twin of the truth: the labels are its errors' thresholds
    rot = np.rad2deg(rotation_angle(T_hyp[..., :3, :3], T_gt[..., :3, :3]))
    dt = np.linalg.norm(T_hyp[..., :3, 3] - T_gt[..., :3, 3], axis=-1) / (2 * cache["radius"][:, None])
    assert np.array_equal(cache["label"], (rot < 10.0) & (dt < 0.25))
    assert (dt > 0.0).all()  # refined at a trial depth, never the truth's translation
    for args, says in (([], "model.refiner"), ([f"model.refiner={tmp_path / 'none'}"], "not found")):
        stderr = refused("train", *grid, *args, f"data={tiny_data}", f"out={tmp_path / 'b'}", *TINY)
        assert says in stderr and "cache" not in stderr  # refused before any work


@pytest.mark.slow
def test_ddp_with_gloo_on_two_processes(tiny_data, tmp_path):
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m",
           "rgbtrack.train", "trainer=ddp", "trainer.precision=fp32", f"data={tiny_data}", f"out={out}",
           "train.max_steps=4", "train.batch_size=4", *TINY]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = _result(proc)
    assert res["step"] == 4 and res["samples_seen"] == 4 * 4 * 2
    assert "2 processes" in proc.stdout + proc.stderr
    assert load_bundle(out / "bundle.pt")["refiner"].provenance["samples_seen"] == 32


@pytest.mark.parametrize("depth_input", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_observed_xyz_is_zero_without_depth(tiny_data, tmp_path, depth_input):
    trainer = _trainer(tiny_data, tmp_path / "r", 1, with_depth=depth_input)
    inputs = {**trainer.task.inputs, "depth_input": depth_input}
    batch = make_batch(trainer.cache, np.arange(4), inputs, None, torch.Generator(), torch.device("cpu"))
    assert batch.A.shape == batch.B.shape == (4, 6, 64, 64)
    assert batch.A[:, 3:].abs().sum() > 0  # the render keeps its xyz
    if depth_input:
        assert batch.B[:, 3:].abs().sum() > 0
    else:
        assert torch.count_nonzero(batch.B[:, 3:]) == 0


@pytest.mark.parametrize("kind", ["refiner", "scorer"])
@pytest.mark.parametrize("size,lo,hi", [("cpu", 0.9e6, 1.5e6), ("full", 15e6, 19e6)])
def test_every_model_and_size_config_builds_its_network(kind, size, lo, hi):
    from rgbtrack.models.info import count_parameters

    cfg = compose_config("train", [f"model={kind}", f"size={size}"])
    task, net, hyp = task_from_config(cfg)
    assert task.kind == kind and hyp.group_size == (1 if kind == "refiner" else 6)
    assert lo < count_parameters(build_net(kind, net)) < hi
    assert task.inputs["crop_size"] == (128 if size == "cpu" else 160)


@pytest.mark.slow
@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error shown without a GPU")
def test_gpu_trainer_without_gpu_is_one_line_error(tiny_data, tmp_path):
    assert "no GPU" in refused("train", "trainer=gpu", f"data={tiny_data}", f"out={tmp_path / 'r'}")
    assert "torchrun" in refused("train", "trainer=ddp", f"data={tiny_data}", f"out={tmp_path / 'r'}")


@pytest.mark.parametrize("capability, expected", [("AVX512", "bf16"), ("AVX2", "fp32"), ("DEFAULT", "fp32")])
def test_auto_precision_uses_bf16_only_on_avx512_cpus(monkeypatch, capability, expected):
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    assert resolve_precision("auto", "cpu") == expected
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    with pytest.raises(RgbtrackError, match="trainer.precision"):
        resolve_precision("half", "cpu", key="trainer.precision")


def test_fresh_caches_every_few_steps_render_new_pairs_of_the_same_instances(tiny_data, tmp_path):
    """cache.refresh_every=2 over 5 steps draws from generations 0, 1 and 2: each a new cache of the same
    instances at new hypotheses, counted apart in the distinct pairs, with the renders reported; only the
    first cache and the current one stay on disk."""
    out = tmp_path / "r"
    run_cli("train", f"data={tiny_data}", f"out={out}", "cache.refresh_every=2", "train.max_steps=5",
            "train.batch_size=4", *TINY)
    prov = load_bundle(out / "bundle.pt", require=("refiner",))["refiner"].provenance
    specs = {m.parent: json.loads(m.read_text())["spec"] for m in (tiny_data / "rgbtrack_cache").glob("*/meta.json")}
    third = [d for d, sp in specs.items() if sp.get("generation") == 2]
    assert len(third) == 1 and not [d for d, sp in specs.items() if sp.get("generation") == 1]  # 1 was deleted
    base = {k: v for k, v in specs[third[0]].items() if k != "generation"}
    first = [d for d, sp in specs.items() if {**sp, "generation": None} == {**base, "generation": None}
             and not sp.get("generation")]
    assert len(first) == 1, specs  # generation 0, the cache a run without refresh uses, stays
    items = prov["cache_items"]
    assert prov["rendered_while_training"] == 2 * items and prov["renders_per_second"] > 0
    assert prov["refresh_every"] == 2 and 8 < prov["distinct_pairs_seen"] <= 20  # 5 steps x 4 rows
    first, third = load_cache(first[0]), load_cache(third[0])
    np.testing.assert_array_equal(first["ids"], third["ids"])  # the same instances...
    np.testing.assert_array_equal(first["T_gt"], third["T_gt"])
    assert not np.allclose(first["T_hyp"], third["T_hyp"])  # ...at other hypotheses
    assert "cache.refresh_every" in refused("train", "model=segmenter", f"data={tiny_data}", f"out={tmp_path / 's'}",
                                            "cache.refresh_every=2")


def test_the_shipped_bundles_training_config_still_builds_its_tasks():
    # train_results.py and resumed runs rebuild tasks from a bundle's saved config, written by older code
    from omegaconf import OmegaConf

    from rgbtrack.cli import SHIPPED_BUNDLE

    entries = load_bundle(SHIPPED_BUNDLE, require=("refiner", "scorer"))
    task, net, hyp = task_from_config(OmegaConf.create(entries["refiner"].provenance["config"]))
    assert task.kind == "refiner" and task.norm == "l2" and hyp.trans_scale_p == 1.0
    assert hyp.distribution == "uniform"  # what older bundles trained with
    # The bundle records in_channels 6 (RGB + xyz), now always the constructors' default.
    def recorded(kind):
        return {"positions": "1d", **{k: v for k, v in entries[kind].net.items() if k != "in_channels"}}

    assert net == recorded("refiner") and entries["refiner"].net["in_channels"] == IN_CHANNELS
    task, net, _ = task_from_config(OmegaConf.create(entries["scorer"].provenance["config"]))
    assert task.kind == "scorer" and net == recorded("scorer")


def test_pairs_seen_counts_the_rows_the_steps_draw():
    from rgbtrack.train.loop import pairs_seen, step_rows

    small = pairs_seen(10, 4, 0, 100, 1)
    assert small == {"distinct_pairs_seen": 10, "uses_per_pair": 40.0}
    big = pairs_seen(100000, 4, 0, 5, 2)  # two processes draw 8 rows a step: (almost surely) all distinct
    rows = {int(r) for s in range(5) for rank in range(2) for r in step_rows(100000, 4, 0, s, rank, 2)}
    assert big["distinct_pairs_seen"] == len(rows) == 40
