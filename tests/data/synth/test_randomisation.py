"""What a scene looks like is drawn per scene (per frame for training backgrounds) and never repeats between
a training set and an evaluation set; the richer scenes still satisfy bop_toolkit's invariants."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh

from rgbtrack.data.bop import BopDataset, calc_2d_bbox
from rgbtrack.data.objects import load_dataset_objects
from rgbtrack.data.photos import photo_library
from rgbtrack.data.synth import job as gen
from rgbtrack.data.synth.assets import build_pool
from rgbtrack.data.synth.scenes import kelvin_to_rgb
from rgbtrack.gen_data import job_from_config
from tests.conftest import compose_config


def _job(tmp_path, *overrides):
    return job_from_config(compose_config("gen_data", ["scene=small", f"out={tmp_path}", "progress=false",
                                                       *overrides]))


def _images(job, scenes: int) -> tuple[set[str], int]:
    """sha1 of every texture and background image the job's first scenes show, and how many there were."""
    objects = gen.load_objects(job)
    pool = build_pool(objects, np.random.default_rng(job.seed))
    photos = photo_library()
    digests, count = set(), 0
    for scene_id in range(scenes):
        _, look, frames = gen.scene_content(job, pool, photos, len(objects), scene_id, 5)
        images = [*(t() for t in look.textures.values()), *(f.background for f in frames)]
        count += len(images)
        digests |= {hashlib.sha1(np.ascontiguousarray(im).tobytes()).hexdigest() for im in images}
    return digests, count


def test_no_evaluation_image_repeats_a_training_image(tmp_path):
    train, n_train = _images(_job(tmp_path, "mode=train", "seed=0"), 4)
    # a training set holds as many distinct backgrounds and textures as it shows (per scene / per frame)
    assert len(train) == n_train
    for mode, seed in (("sequence", 0), ("sequence", 1000), ("train", 1000)):
        held_out, _ = _images(_job(tmp_path, f"mode={mode}", f"seed={seed}"), 2)
        assert not train & held_out, (mode, seed)


def test_colour_temperatures_span_warm_to_cool():
    warm, cool = kelvin_to_rgb(2700), kelvin_to_rgb(7000)
    assert warm.max() == pytest.approx(1) and cool.max() == pytest.approx(1)
    assert warm[0] > warm[2] + 0.4 and cool[2] > cool[0] - 0.1  # orange-ish vs white-blue


def _visible_surface_points(mesh: trimesh.Trimesh, T: np.ndarray, n: int = 300) -> np.ndarray:
    """(P, 3) camera-frame surface points of the posed mesh that the camera at the origin sees first."""
    posed = mesh.copy().apply_transform(T)
    pts, _ = trimesh.sample.sample_surface(posed, n, seed=0)
    dirs = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    hits, ray_ids, _ = posed.ray.intersects_location(np.zeros_like(pts), dirs, multiple_hits=False)
    first = np.full(len(pts), np.inf)
    first[ray_ids] = np.linalg.norm(hits, axis=1)
    return pts[np.abs(first - np.linalg.norm(pts, axis=1)) < 1e-4]


@pytest.mark.parametrize("held", [0.0, 1.0])
def test_richer_scenes_keep_bop_invariants(tmp_path, held):
    """bop_toolkit's check_bop-style invariants on held-in-the-air and resting scenes, with shadows, photo
    backgrounds and wide focal ranges: visible surface points project into the masks, depth equals a ray
    cast against the posed model, and masks agree with scene_gt_info."""
    gen.run(_job(tmp_path, "n=10", "seed=5", f"scene.p_held={held}", "scene.p_shadow=1.0"))
    ds = BopDataset(tmp_path, "train_pbr")
    objects = load_dataset_objects(tmp_path)
    checked = 0
    for scene in ds.scene_ids():
        for im in ds.im_ids(scene):
            f = ds.read_frame(scene, im)
            K = f.camera.K
            for gt, m, mv, info in zip(f.gts, f.masks, f.masks_visib, f.infos, strict=True):
                assert info.px_count_all == m.sum() and info.px_count_visib == mv.sum()
                assert not (mv & ~m).any()
                assert info.bbox_visib == calc_2d_bbox(mv)
                if info.px_count_visib:  # bbox_obj is [-1] * 4 for an object hidden entirely
                    assert info.bbox_obj == calc_2d_bbox(m)
                if info.px_count_all < 30:
                    continue
                mesh = objects[gt.obj_id].mesh
                pts = _visible_surface_points(mesh, gt.T_cam_obj)
                uv = (pts @ K.T)[:, :2] / pts[:, 2:]
                uv = np.round(uv).astype(int)
                inside = (uv[:, 0] >= 0) & (uv[:, 0] < m.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < m.shape[0])
                uv = uv[inside]
                # a point on the silhouette's edge may round to the pixel next to it
                grown = m | np.roll(m, 1, 0) | np.roll(m, -1, 0) | np.roll(m, 1, 1) | np.roll(m, -1, 1)
                assert grown[uv[:, 1], uv[:, 0]].mean() > 0.99
                # depth at visible pixels equals the ray cast's z (BOP depth: 0.1 mm steps)
                ys, xs = np.nonzero(mv & (f.depth > 0))
                if len(ys) == 0:
                    continue
                pick = np.random.default_rng(0).choice(len(ys), min(40, len(ys)), replace=False)
                rays = np.linalg.solve(K, np.stack([xs[pick], ys[pick], np.ones(len(pick))]).astype(float)).T
                posed = mesh.copy().apply_transform(gt.T_cam_obj)
                hits, ray_ids, _ = posed.ray.intersects_location(np.zeros_like(rays), rays, multiple_hits=False)
                z_ray = hits[:, 2]
                z_img = f.depth[ys[pick][ray_ids], xs[pick][ray_ids]]
                assert len(ray_ids) >= 0.9 * len(pick)
                assert np.median(np.abs(z_ray - z_img)) < 1e-3
                checked += 1
    assert checked >= 5
