"""The trained networks applied to pose hypotheses: refine poses, score hypotheses.

Training's validation, the results scripts and the tracker all run the networks through these, so the
networks see the same crops everywhere. A ``CropTarget`` is the hypotheses of one object in one image;
``PoseRefiner.refine`` refines any number of them together (each network call mixes their crops).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from rgbtrack.geometry.flow import map_grid, pose_gauss_newton, subsample
from rgbtrack.models.crops import CropPairs, crop_pairs
from rgbtrack.models.inputs import pair_inputs
from rgbtrack.models.precision import autocast, resolve_precision
from rgbtrack.models.refiner import FLOW_STRIDE, FlowOutput, RefineOutput, apply_refine
from rgbtrack.render.base import Renderer


@dataclass
class CropTarget:
    """N hypotheses of one object in one image.

    Attributes:
        rgb: (H, W, 3) uint8 observed image; K: (3, 3); depth: (H, W) metres or None.
        mesh_id: the object's mesh index in the renderer; radius: half its diameter, metres.
        T_cam_obj: (N, 4, 4) hypotheses of the centred mesh.
    """

    rgb: np.ndarray
    K: np.ndarray
    depth: np.ndarray | None
    mesh_id: int
    radius: float
    T_cam_obj: np.ndarray


class _CropNet:
    """A network, the renderer that draws its A crops, and how its crop pairs are made (ModelEntry.inputs).

    precision: what the network's forward pass runs in (``rgbtrack.models.precision``; "auto" resolves for
    the device); poses and scores come back in float64 / float32 either way."""

    def __init__(self, model: torch.nn.Module, renderer: Renderer, inputs: dict,
                 device: str | torch.device = "cpu", batch_size: int = 64, precision: str = "fp32"):
        self.model = model
        self.renderer = renderer
        self.inputs = dict(inputs)
        self.device = torch.device(device)
        self.batch_size = batch_size
        self.precision = resolve_precision(precision, str(self.device))

    def crop_inputs(self, target: CropTarget, observed_xyz: bool | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor, CropPairs]:
        """Network inputs A, B (N, C, S, S) for the target's hypotheses and the crop pairs they came from.

        observed_xyz: whether B's xyz comes from the target's depth; None = as the network was trained
        (zeros for RGB-only networks). True feeds depth to an RGB-only network (the "last depth" ablation)."""
        use_xyz = self.inputs["depth_input"] if observed_xyz is None else observed_xyz
        T = np.asarray(target.T_cam_obj, np.float64).reshape(-1, 4, 4)
        pairs = crop_pairs(self.renderer, target.mesh_id, target.rgb, target.depth if use_xyz else None, target.K,
                           T, target.radius, self.inputs["crop_ratio"], self.inputs["crop_size"])
        n = len(T)
        A, B = pair_inputs(
            torch.from_numpy(pairs.rgb_A), torch.from_numpy(pairs.depth_A), torch.from_numpy(pairs.rgb_B),
            None if pairs.depth_B is None else torch.from_numpy(pairs.depth_B), torch.from_numpy(pairs.K_crop),
            torch.as_tensor(T[:, :3, 3], dtype=torch.float32), torch.full((n,), float(target.radius)),
            min_depth=self.inputs["min_depth"],
        )
        return A.to(self.device), B.to(self.device), pairs


def pose_from_flow(out: FlowOutput, A: torch.Tensor, T: np.ndarray, radius: torch.Tensor, K_crop: np.ndarray,
                   min_conf: float = 0.9, min_points: int = 6) -> np.ndarray:
    """The poses (N, 4, 4) float64 that the flow head's correspondences give: each rendered pixel of A (its
    normalised xyz, channels 3:6) whose confidence is at least ``min_conf``, as an object point of the
    hypothesis T (N, 4, 4), matched to where its flow lands in the observed crop; weighted by its confidence
    in a robust Gauss-Newton solve in the crop's K_crop (N, 3, 3) (``pose_gauss_newton``). A hypothesis with
    fewer than ``min_points`` matches stays. radius: (N,) metres. min_conf 0.9 measured best of 0.5-0.95
    (docs/results.md#the-flow-head): the less confident matches of a large first step pull it astray."""
    S = A.shape[-1]
    grid = map_grid(S, FLOW_STRIDE).numpy().reshape(2, -1).T  # (h w, 2)
    xyz = subsample(A[:, 3:6].float(), FLOW_STRIDE).cpu().numpy()
    flow = out.flow.float().cpu().numpy()
    conf = torch.sigmoid(out.conf.float()).cpu().numpy()
    r = radius.cpu().numpy()
    T_new = np.array(T, np.float64)
    for i in range(len(T)):
        p = xyz[i].reshape(3, -1).T
        c = conf[i].reshape(-1)
        use = (np.abs(p).sum(1) > 0) & (c >= min_conf)
        if use.sum() < min_points:
            continue
        p_obj = (p[use] * r[i]) @ T[i, :3, :3]  # R^T (p_cam - t): the xyz map is p_cam - t in radii
        uv = grid[use] + flow[i].reshape(2, -1).T[use]
        T_new[i] = pose_gauss_newton(p_obj, uv, c[use], K_crop[i], T[i])
    return T_new


class PoseRefiner(_CropNet):
    """RefineNet on pose hypotheses: the one refine path of training, validation and inference."""

    @torch.no_grad()
    def step(self, A: torch.Tensor, B: torch.Tensor, T: np.ndarray, radius: torch.Tensor,
             K_crop: np.ndarray | None = None) -> np.ndarray:
        """One iteration of hypotheses T (N, 4, 4) whose crop inputs A, B (N, C, S, S) are made; radius (N,)
        metres; K_crop (N, 3, 3) the crops' intrinsics (a flow head solves the pose in them). Runs in
        mini-batches of ``batch_size`` -> (N, 4, 4) float64."""
        out_T = np.empty_like(np.asarray(T, np.float64))
        bs, inputs = self.batch_size, self.inputs
        for s in range(0, len(T), bs):
            with autocast(self.precision, self.device):
                out = self.model(A[s : s + bs], B[s : s + bs])
            if isinstance(out, FlowOutput):
                if K_crop is None:
                    raise ValueError("a flow-head refiner needs the crops' K_crop")
                out_T[s : s + bs] = pose_from_flow(out, A[s : s + bs], np.asarray(T[s : s + bs], np.float64),
                                                   radius[s : s + bs], K_crop[s : s + bs])
                continue
            out = RefineOutput(trans=out.trans.float(), rot=out.rot.float())  # the pose update in fp32
            T_new = apply_refine(torch.as_tensor(T[s : s + bs], dtype=torch.float32, device=self.device), out,
                                 radius[s : s + bs].to(self.device), inputs["rot_rep"], inputs["rot_normalizer"],
                                 inputs["trans_rep"])
            out_T[s : s + bs] = T_new.double().cpu().numpy()
        return out_T

    @torch.no_grad()
    def refine(self, targets: list[CropTarget], iterations: int, observed_xyz: bool | None = None
               ) -> list[np.ndarray]:
        """Refine every target's hypotheses ``iterations`` times -> one (N_i, 4, 4) float64 per target.

        observed_xyz: see ``crop_inputs``."""
        Ts = [np.asarray(t.T_cam_obj, np.float64).reshape(-1, 4, 4).copy() for t in targets]
        for _ in range(iterations):
            A, B, Ks = [], [], []
            for t, T in zip(targets, Ts, strict=True):
                a, b, pairs = self.crop_inputs(replace(t, T_cam_obj=T), observed_xyz)
                A.append(a)
                B.append(b)
                Ks.append(pairs.K_crop)
            radius = torch.cat([torch.full((len(T),), float(t.radius)) for t, T in zip(targets, Ts, strict=True)])
            T_all = self.step(torch.cat(A), torch.cat(B), np.concatenate(Ts), radius, np.concatenate(Ks))
            Ts = np.split(T_all, np.cumsum([len(T) for T in Ts])[:-1])
        return Ts


class PoseScorer(_CropNet):
    """ScoreNet on the hypotheses of one target, all compared as one group."""

    @torch.no_grad()
    def score(self, target: CropTarget) -> np.ndarray:
        """Scores (N,) of the target's N hypotheses; higher is better."""
        A, B, _ = self.crop_inputs(target)
        n = len(np.asarray(target.T_cam_obj).reshape(-1, 4, 4))
        with autocast(self.precision, self.device):
            return self.model(A, B, group_size=n, chunk=self.batch_size)[0].float().cpu().numpy()

