"""What differs between training the refiner and the scorer: batches, loss, validation metrics.

The loop (``rgbtrack.train.loop``) is shared; a task turns cache rows into network inputs, computes
the loss, and validates on held-out frames by running the network as inference does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.objects import ObjectSet
from rgbtrack.geometry.pose_error import adds
from rgbtrack.models.inputs import IN_CHANNELS, pair_inputs
from rgbtrack.models.predictors import CropTarget, PoseRefiner, PoseScorer
from rgbtrack.models.refiner import FlowOutput, RefineOutput, decoded_rotation, refine_targets
from rgbtrack.train.augment import AugmentSpec, augment_rendered, augment_rgb
from rgbtrack.train.losses import flow_loss, flow_targets, pairwise_hinge, refiner_loss
from rgbtrack.train.perturb import perturb_poses, symmetric_rotation_error
from rgbtrack.train.samples import HypothesisSpec, Instance, registration_hypotheses, sample_hypotheses


@dataclass
class PairBatch:
    """N = items x group_size crop pairs: A, B (N, C, S, S); T_hyp, T_gt (N, 4, 4); radius, label, obj_id (N,);
    K_crop (N, 3, 3); mask_B (N, S, S) bool, the object's visible mask in the observed crop."""

    A: torch.Tensor
    B: torch.Tensor
    T_hyp: torch.Tensor
    T_gt: torch.Tensor
    radius: torch.Tensor
    label: torch.Tensor
    group_size: int
    obj_id: torch.Tensor
    K_crop: torch.Tensor
    mask_B: torch.Tensor


def make_batch(cache: dict[str, np.ndarray], idx: np.ndarray, inputs: dict, augment: AugmentSpec | None,
               g: torch.Generator, device: torch.device) -> PairBatch:
    """Cache rows ``idx`` -> network inputs; the observed crops are augmented with draws from ``g`` (their
    backgrounds swapped behind the cache's mask_B, when it has one), then the rendered ones."""
    L = cache["rgb_A"].shape[1]

    def rows(key: str) -> torch.Tensor:
        a = cache[key][idx]
        return torch.from_numpy(np.ascontiguousarray(a.reshape(len(idx) * L, *a.shape[2:])))

    rgb_A = rows("rgb_A").permute(0, 3, 1, 2).float() / 255.0
    rgb_B = rows("rgb_B").permute(0, 3, 1, 2).float() / 255.0
    if augment is not None:
        rgb_B = augment_rgb(rgb_B, augment, g, rows("mask_B") if "mask_B" in cache else None)
        rgb_A = augment_rendered(rgb_A, augment, g)
    T_hyp = rows("T_hyp")
    radius = torch.from_numpy(np.repeat(cache["radius"][idx], L)).float()
    A, B = pair_inputs(
        rgb_A, rows("depth_A").float(), rgb_B, rows("depth_B").float() if inputs["depth_input"] else None,
        rows("K_crop"), T_hyp[:, :3, 3], radius, min_depth=inputs["min_depth"],
    )
    return PairBatch(
        A=A.to(device, memory_format=torch.channels_last), B=B.to(device, memory_format=torch.channels_last),
        T_hyp=T_hyp.to(device), T_gt=rows("T_gt").to(device), radius=radius.to(device),
        label=rows("label").to(device), group_size=L,
        obj_id=torch.from_numpy(np.repeat(cache["obj_id"][idx], L)).to(device),
        K_crop=rows("K_crop").to(device),
        mask_B=(rows("mask_B").bool() if "mask_B" in cache else torch.ones(A.shape[0], *A.shape[-2:], dtype=bool)
                ).to(device),
    )


@dataclass
class ValFrame:
    """A held-out frame and one object instance in it (its visible mask too), loaded once for validation.

    T_gt (4, 4) is the pose of the centred mesh; symmetries (S, 4, 4) and points (P, 3) are of the centred
    mesh too; mesh_id indexes the renderer's meshes (``ObjectSet.index``), radius is in metres."""

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_gt: np.ndarray
    obj_id: int
    mesh_id: int
    radius: float
    symmetries: np.ndarray
    points: np.ndarray
    mask: np.ndarray
    mesh: trimesh.Trimesh  # centred, metres (the template bank's key, for groups of source "templates")

    def target(self, T: np.ndarray, depth: bool = True) -> CropTarget:
        """Hypotheses T (N, 4, 4) of this instance, as the networks take them (observed depth if ``depth``)."""
        return CropTarget(self.rgb, self.K, self.depth if depth else None, self.mesh_id, self.radius, T)


def load_val_frames(ds: BopDataset, instances: list[Instance], objects: ObjectSet, n: int) -> list[ValFrame]:
    """Up to n instances spread evenly over the held-out scenes."""
    pick = np.unique(np.linspace(0, len(instances) - 1, min(n, len(instances))).round().astype(int))
    frames = []
    for i in pick:
        inst = instances[i]
        f = ds.read_frame(inst.scene_id, inst.im_id)
        obj = objects[inst.obj_id]
        frames.append(ValFrame(
            rgb=f.rgb, depth=f.depth, K=f.camera.K, T_gt=obj.to_centred(f.gts[inst.gt_id].T_cam_obj),
            obj_id=inst.obj_id, mesh_id=objects.index(inst.obj_id), radius=obj.radius,
            symmetries=obj.symmetries, points=obj.model_points(), mask=f.masks_visib[inst.gt_id], mesh=obj.mesh,
        ))
    return frames


class _PairTask:
    """What the loop asks of a task whose cache holds crop pairs (rgb_A: (N, L, S, S, 3), L pairs an item)."""

    inputs: dict

    def n_items(self, cache: dict) -> int:
        return len(cache["rgb_A"])

    def items_per_step(self, batch_size: int, cache: dict) -> int:
        return max(1, batch_size // cache["rgb_A"].shape[1])

    def make_batch(self, cache: dict, idx: np.ndarray, augment: AugmentSpec | None, g: torch.Generator,
                   device: torch.device) -> PairBatch:
        return make_batch(cache, idx, self.inputs, augment, g, device)

    def describe(self, model) -> str:
        from rgbtrack.models.info import describe

        gs = self.hypotheses.group_size if self.kind == "scorer" else None
        return describe(model, self.inputs["crop_size"], IN_CHANNELS, gs)

    @staticmethod
    def log_images(tb, batch: PairBatch, step: int) -> None:
        k = min(8, len(batch.A))
        grid = torch.cat([batch.A[:k, :3], batch.B[:k, :3]], 0).float().cpu().clamp(0, 1)
        tb.add_images("crops/rendered_A_top_observed_B_bottom", grid, step)


class RefinerTask(_PairTask):
    """L2 / L1 on the pose update (regression head) or the per-pixel flow loss (flow head); validation refines
    start poses drawn as in training 1..k times and reports ADD-S and errors."""

    kind = "refiner"

    def __init__(self, inputs: dict, w_trans: float, w_rot: float, hypotheses: HypothesisSpec,
                 val_iterations: int, norm: str = "l2"):
        self.inputs = inputs
        self.w_trans, self.w_rot, self.norm = w_trans, w_rot, norm
        self.hypotheses = hypotheses
        self.val_iterations = val_iterations

    def loss(self, model, batch: PairBatch) -> tuple[torch.Tensor, dict]:
        out = model(batch.A, batch.B)
        if isinstance(out, FlowOutput):
            flow, on, seen = flow_targets(batch.A, batch.T_hyp, batch.T_gt, batch.radius, batch.K_crop, batch.mask_B)
            return flow_loss(out, flow, on, seen)
        out = RefineOutput(trans=out.trans.float(), rot=out.rot.float())
        rot_rep, rot_norm = self.inputs["rot_rep"], self.inputs["rot_normalizer"]
        t_target, r_target = refine_targets(batch.T_hyp, batch.T_gt, batch.radius, rot_rep, self.inputs["trans_rep"])
        r_pred = decoded_rotation(out, rot_rep, rot_norm)
        scale = rot_norm if rot_rep == "axis_angle" else 1.0
        return refiner_loss(out.trans, t_target, r_pred, r_target, self.w_trans, self.w_rot, scale, self.norm)

    def start_poses(self, frames: list[ValFrame], seed: int) -> list[np.ndarray]:
        """The fixed start pose of each validation frame (same at every validation): drawn as training draws
        them (the uniform recipe: from its full range, no translation scaling)."""
        rng = np.random.default_rng([seed, 7919])
        h = self.hypotheses
        if h.distribution == "uniform":
            return [perturb_poses(f.T_gt[None], rng, h.trans_max, np.deg2rad(h.rot_max_deg))[0] for f in frames]
        return [sample_hypotheses(f.T_gt, rng, h)[0] for f in frames]

    def refine_poses(self, model, frames: list[ValFrame], renderer, seed: int, device) -> np.ndarray:
        """The fixed perturbed start poses, then the poses after each of k refine iterations -> (k+1, N, 4, 4)."""
        T0 = self.start_poses(frames, seed)
        poses = np.zeros((self.val_iterations + 1, len(frames), 4, 4))
        ref = PoseRefiner(model, renderer, self.inputs, device)
        for j, (f, T) in enumerate(zip(frames, T0, strict=True)):
            for it in range(self.val_iterations + 1):
                if it:
                    T = ref.refine([f.target(T[None])], 1)[0][0]
                poses[it, j] = T
        return poses

    @staticmethod
    def summary(errs: np.ndarray) -> dict[str, float]:
        """Mean ADD-S (mm), rotation (deg) and translation (mm) errors per iteration of pose_error_table's
        (k+1, N, 3), and adds_ratio, the ADD-S after k iterations over the start's."""
        out = {}
        for it, m in enumerate(errs.mean(1)):
            out.update({f"adds_mm/iter{it}": m[0], f"rot_deg/iter{it}": m[1], f"trans_mm/iter{it}": m[2]})
        out["adds_ratio"] = out[f"adds_mm/iter{len(errs) - 1}"] / max(out["adds_mm/iter0"], 1e-9)
        return out

    def validate(self, model, frames: list[ValFrame], renderer, seed: int, device) -> dict[str, float]:
        """Mean errors after 0..k refine iterations (summary of refine_poses)."""
        return self.summary(pose_error_table(self.refine_poses(model, frames, renderer, seed, device),
                                             frames))

    def val_images(self, model, frames: list[ValFrame], renderer, seed: int, device,
                 n: int = 4) -> np.ndarray:
        """Image grid (H, W, 3) uint8: per row, the observed crop, then the render at the start pose and
        after k iterations blended over it (all in the start pose's window)."""
        rows = []
        ref = PoseRefiner(model, renderer, self.inputs, device)
        for f, T0 in list(zip(frames, self.start_poses(frames, seed), strict=True))[:n]:
            Tk = ref.refine([f.target(T0[None])], self.val_iterations)[0][0]
            _, _, pairs = ref.crop_inputs(f.target(T0[None], depth=False))
            S = self.inputs["crop_size"]
            after = renderer.render_poses(f.mesh_id, Tk[None], pairs.K_crop, S, S)
            obs = pairs.rgb_B[0].astype(np.float32)
            rows.append(np.concatenate([obs, _blend(obs, pairs.rgb_A[0], pairs.depth_A[0]),
                                        _blend(obs, after.rgb[0], after.depth[0])], 1))
        return np.concatenate(rows, 0).astype(np.uint8)

    @staticmethod
    def better(new: dict, old: dict | None) -> bool:
        return old is None or new["adds_ratio"] < old["adds_ratio"]


def _blend(obs: np.ndarray, render: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """The render laid half-transparent over the observed crop where it covers the object."""
    return np.where(depth[..., None] > 0, 0.5 * obs + 0.5 * render, obs)


def pose_errors(T: np.ndarray, f: ValFrame) -> tuple[float, float, float]:
    """(ADD-S mm, symmetry-aware rotation error deg, translation error mm) of T (4, 4) against f's ground truth."""
    a = adds(T[:3, :3], T[:3, 3], f.T_gt[:3, :3], f.T_gt[:3, 3], f.points) * 1000.0
    r = np.rad2deg(symmetric_rotation_error(T[None, :3, :3], f.T_gt[:3, :3], f.symmetries)[0])
    return a, r, float(np.linalg.norm(T[:3, 3] - f.T_gt[:3, 3]) * 1000.0)


def pose_error_table(poses: np.ndarray, frames: list[ValFrame]) -> np.ndarray:
    """pose_errors of poses (K, N, 4, 4), row n against frames[n] -> (K, N, 3)."""
    return np.array([[pose_errors(T, f) for T, f in zip(P, frames, strict=True)] for P in poses])


class ScorerTask(_PairTask):
    """Pairwise hinge within each group; validation: how often the top-scored hypothesis is right.

    refiner: the ModelEntry that refines registration's hypotheses (``hypotheses.source`` "grid" or
    "templates"), in validation too.
    """

    kind = "scorer"

    def __init__(self, inputs: dict, margin: float, hypotheses: HypothesisSpec, refiner=None):
        if hypotheses.source != "random" and refiner is None:
            raise ValueError(f"a scorer on {hypotheses.source} hypotheses needs the refiner that refines them")
        self.inputs = inputs
        self.margin = margin
        self.hypotheses = hypotheses
        self.refiner = refiner

    def groups(self, frames: list[ValFrame], renderer, seed: int, device) -> list[np.ndarray]:
        """The fixed hypothesis group (L, 4, 4) of each validation frame, made as training makes them."""
        rng = np.random.default_rng([seed, 104729])
        h = self.hypotheses
        if h.source == "random":
            return [sample_hypotheses(f.T_gt, rng, h) for f in frames]
        ref = PoseRefiner(self.refiner.build(device), renderer, self.refiner.inputs, device)
        out = []
        for f in frames:
            def refine(T, f=f):
                return ref.refine([f.target(T, depth=False)], h.refine_iterations)[0]

            out.append(registration_hypotheses(h, f.T_gt, f.symmetries, f.mask, f.K, rng, refine, renderer, f.mesh_id,
                                               f.mesh, f.radius))
        return out

    def loss(self, model, batch: PairBatch) -> tuple[torch.Tensor, dict]:
        logits = model(batch.A, batch.B, group_size=batch.group_size).float()
        label = batch.label.view(-1, batch.group_size)
        loss = pairwise_hinge(logits, label, self.margin)
        top = logits.argmax(1)
        acc = label.gather(1, top[:, None]).float().mean()
        return loss, {"hinge": loss.detach(), "top1_positive": acc.detach()}

    def validate(self, model, frames: list[ValFrame], renderer, seed: int, device) -> dict[str, float]:
        """Fraction of groups whose top hypothesis is within positive_deg (and 1 cm) of ground truth; for grid
        and template groups also how often a perfect pick would be (``oracle``: any hypothesis within
        positive_deg)."""
        ok_rot, ok_both, oracle = [], [], []
        scorer = PoseScorer(model, renderer, self.inputs, device)
        for f, T in zip(frames, self.groups(frames, renderer, seed, device), strict=True):
            rot = np.array([pose_errors(Ti, f)[1] for Ti in T])
            i = int(np.argmax(scorer.score(f.target(T))))
            _, r, t = pose_errors(T[i], f)
            ok_rot.append(r < self.hypotheses.positive_deg)
            ok_both.append(r < self.hypotheses.positive_deg and t < 10.0)
            oracle.append(rot.min() < self.hypotheses.positive_deg)
        out = {"top1_within_deg": float(np.mean(ok_rot)), "top1_within_deg_1cm": float(np.mean(ok_both))}
        if self.hypotheses.source != "random":
            return out | {"oracle": float(np.mean(oracle))}
        return out | {"chance": self.hypotheses.n_pos / self.hypotheses.group_size}

    @staticmethod
    def better(new: dict, old: dict | None) -> bool:
        return old is None or new["top1_within_deg"] > old["top1_within_deg"]
