"""Augmentation of observed crops: each op on its own, background swap behind the visible mask, seeded draws,
and the crop cache's mask_B that the swap keeps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import trimesh

from rgbtrack.config import build, conf_defaults
from rgbtrack.data.bop import BopDataset, BopSceneWriter, CameraInfo, GTPose, scene_dir, write_models
from rgbtrack.data.objects import load_dataset_objects, models_info_from_mesh
from rgbtrack.errors import ConfigError
from rgbtrack.geometry.se3 import make_T
from rgbtrack.render import make_renderer
from rgbtrack.train.augment import AugmentSpec, augment_rendered, augment_rgb, background_banks
from rgbtrack.train.samples import FIELDS, CacheSpec, HypothesisSpec, Instance, render_item
from rgbtrack.train.tasks import make_batch

P_KEYS = [f.name for f in dataclasses.fields(AugmentSpec) if f.name.startswith("p_")]
NEW_OPS = ["p_background", "p_white_balance", "p_gamma", "p_motion_blur", "p_shot_noise", "p_jpeg"]


def _spec(**over) -> AugmentSpec:
    """The YAML's spec with every op off, a small background bank, then ``over``."""
    node = {**conf_defaults("train.yaml", "augment"), **{k: 0.0 for k in P_KEYS}, "background_bank": 8, **over}
    return build(AugmentSpec, node, where="augment")


def _images(n=4, s=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = 0.1 + 0.8 * torch.rand(n, 3, s, s, generator=g)
    yy, xx = torch.meshgrid(torch.arange(s), torch.arange(s), indexing="ij")
    mask = ((yy - s / 2) ** 2 + (xx - s / 2) ** 2 < (s / 4) ** 2).expand(n, -1, -1).clone()
    return rgb, mask


def _g(seed=0):
    return torch.Generator().manual_seed(seed)


def test_the_yaml_defaults_build_and_bad_values_are_refused():
    spec = build(AugmentSpec, conf_defaults("train.yaml", "augment"), where="augment")
    assert all(0 < getattr(spec, k) < 1 for k in P_KEYS if k != "p_rendered_color") and spec.background_dir is None
    assert 0 <= spec.p_rendered_color < 1
    with pytest.raises(ConfigError, match=r"^augment: motion_kernel must be odd"):
        _spec(motion_kernel=[4, 9])
    with pytest.raises(ConfigError, match=r"^augment: p_jpeg must be in \[0, 1\]"):
        _spec(p_jpeg=1.5)


def test_all_off_leaves_the_image_bit_for_bit():
    rgb, mask = _images()
    np.testing.assert_array_equal(augment_rgb(rgb, _spec(), _g(), mask).numpy(), rgb.numpy())


@pytest.mark.parametrize("key", NEW_OPS)
def test_each_new_op_changes_the_image_at_p1_and_not_at_p0(key):
    rgb, mask = _images()
    on = augment_rgb(rgb, _spec(**{key: 1.0}), _g(), mask)
    assert on.shape == rgb.shape and 0.0 <= on.min() and on.max() <= 1.0
    assert (on - rgb).abs().amax((1, 2, 3)).min() > 1e-3, f"{key}=1 left an image as it was"
    off = augment_rgb(rgb, _spec(**{key: 0.0}), _g(), mask)
    np.testing.assert_array_equal(off.numpy(), rgb.numpy())


def test_the_rendered_crop_gets_the_colour_jitter_only_when_asked():
    rgb, _ = _images()
    g = _g()
    assert augment_rendered(rgb, _spec(p_color=1.0), g) is rgb  # p_rendered_color 0: untouched, no draws
    assert torch.equal(g.get_state(), _g().get_state())
    on = augment_rendered(rgb, _spec(p_color=1.0, p_rendered_color=1.0), _g())
    assert on.shape == rgb.shape and 0.0 <= on.min() and on.max() <= 1.0
    assert (on - rgb).abs().amax((1, 2, 3)).min() > 1e-3


def test_background_swap_changes_only_what_is_outside_the_mask():
    rgb, mask = _images(n=6)
    out = augment_rgb(rgb, _spec(p_background=1.0), _g(1), mask)
    inside = mask[:, None].expand_as(rgb)
    np.testing.assert_array_equal(out[inside].numpy(), rgb[inside].numpy())
    changed = (out != rgb).any(1)  # (N, S, S)
    assert (changed[~mask].float().mean() > 0.9).item()
    # photos only, then textures only: both banks are used
    for frac in (0.0, 1.0):
        o = augment_rgb(rgb, _spec(p_background=1.0, background_photo_frac=frac), _g(1), mask)
        np.testing.assert_array_equal(o[inside].numpy(), rgb[inside].numpy())
    # without a mask there is nothing to swap behind
    np.testing.assert_array_equal(augment_rgb(rgb, _spec(p_background=1.0), _g(1), None).numpy(), rgb.numpy())


def test_background_banks_hold_photos_and_textures():
    photos, textures = background_banks(24, 32, 8)
    assert photos.shape == textures.shape == (8, 3, 24, 32) and photos.dtype == torch.uint8
    assert photos.float().std() > 10 and textures.float().std() > 10
    assert background_banks(24, 32, 8)[0] is photos  # made once per process


def test_draws_are_seeded_and_outputs_stay_in_range():
    rgb, mask = _images(n=8)
    spec = _spec(**{k: 1.0 for k in P_KEYS}, background_photo_frac=0.5)
    a = augment_rgb(rgb, spec, _g(5), mask)
    b = augment_rgb(rgb, spec, _g(5), mask)
    c = augment_rgb(rgb, spec, _g(6), mask)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.equal(a, c)
    assert a.shape == rgb.shape and a.dtype == rgb.dtype and 0.0 <= a.min() and a.max() <= 1.0
    d = augment_rgb(rgb, build(AugmentSpec, conf_defaults("train.yaml", "augment")), _g(5), mask)
    assert d.shape == rgb.shape and 0.0 <= d.min() and d.max() <= 1.0
    assert torch.equal(rgb, _images(n=8)[0])  # the input is not written


# ---- the cache's mask_B ------------------------------------------------------------------------------------

W, H = 320, 240
K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
GREY = 90


@pytest.fixture(scope="module")
def occluded_box(tmp_path_factory):
    """One train_pbr frame of a box on a grey background, its left third hidden by a grey occluder: the
    visible mask is where the image is not grey."""
    root = tmp_path_factory.mktemp("masked_bop")
    mesh = trimesh.creation.box((0.08, 0.06, 0.05))
    mesh.visual.vertex_colors = np.tile([200, 120, 60, 255], (len(mesh.vertices), 1))
    write_models(root / "models", {1: mesh}, {1: models_info_from_mesh(mesh)})
    pose = make_T(np.eye(3), [0.0, 0.0, 0.5])
    r = make_renderer("mujoco")
    r.set_meshes([mesh])
    ren = r.render_poses(0, pose[None], K, W, H)
    amodal = ren.depth[0] > 0
    cols = np.nonzero(amodal.any(0))[0]
    visible = amodal.copy()
    visible[:, : cols[0] + (cols[-1] - cols[0]) // 3] = False
    rgb = np.full((H, W, 3), GREY, np.uint8)
    rgb[visible] = ren.rgb[0][visible]
    depth = np.where(visible, ren.depth[0], 0).astype(np.float32)
    with BopSceneWriter(scene_dir(root, "train_pbr", 0), rgb_ext=".png") as w:
        w.add_frame(0, rgb, depth, CameraInfo(K), [GTPose(1, pose)], amodal[None], visible[None])
    return root


def test_the_cache_holds_the_visible_mask_cut_like_the_observed_crop(occluded_box):
    assert "mask_B" in FIELDS
    ds, objects = BopDataset(occluded_box), load_dataset_objects(occluded_box)
    r = make_renderer("mujoco")
    r.set_meshes(objects.meshes)
    hyp = HypothesisSpec(group_size=1, trans_max=(0.01, 0.01, 0.02), rot_max_deg=10.0, trans_scale_p=0.5)
    spec = CacheSpec(scene_ids=(0,), obj_ids=None, min_visib=0.1, per_instance=1, crop_size=64, crop_ratio=1.2,
                     hypotheses=hyp, seed=0, renderer="mujoco")
    item = render_item(r, objects, ds.read_frame(0, 0), Instance(0, 0, 0, 1), spec, np.random.default_rng(0))
    m = item["mask_B"]
    assert m.shape == (1, 64, 64) and m.dtype == bool
    not_grey = (np.abs(item["rgb_B"].astype(int) - GREY) > 8).any(-1)
    iou = (m & not_grey).sum() / (m | not_grey).sum()
    assert m.sum() > 200 and iou > 0.9, iou
    assert m.sum() < 0.85 * (item["depth_A"] > 0).sum()  # the occluded third is not in it

    # make_batch swaps the background behind it: the object's pixels stay, the grey goes
    cache = {k: np.stack([v]) for k, v in item.items() if v is not None}
    inputs = {"depth_input": False, "min_depth": 0.001}
    args = (cache, np.array([0]), inputs)
    plain = make_batch(*args, None, _g(), torch.device("cpu")).B[:, :3]
    swapped = make_batch(*args, _spec(p_background=1.0), _g(), torch.device("cpu")).B[:, :3]
    inside = torch.from_numpy(m)[:, None].expand_as(plain)
    torch.testing.assert_close(swapped[inside], plain[inside], rtol=0, atol=0)
    assert (swapped != plain).any(1)[~torch.from_numpy(m)].float().mean() > 0.9

    # the rendered crop's jitter changes A and leaves B's draws as they were
    both = make_batch(*args, _spec(p_background=1.0, p_color=1.0, p_rendered_color=1.0), _g(), torch.device("cpu"))
    only_B = make_batch(*args, _spec(p_background=1.0, p_color=1.0), _g(), torch.device("cpu"))
    torch.testing.assert_close(both.B, only_B.B, rtol=0, atol=0)
    assert (both.A[:, :3] - only_B.A[:, :3]).abs().max() > 1e-3
    torch.testing.assert_close(both.A[:, 3:], only_B.A[:, 3:], rtol=0, atol=0)  # the xyz is not jittered
