"""The trained networks applied to pose hypotheses of one image: refine poses, score hypotheses.

These wrap a network with its crop settings, the renderer and the mesh, so validation, the training
results and the tracker all run the networks the same way.
"""

from __future__ import annotations

import numpy as np
import torch

from rgbtrack.infer.crops import crop_pairs
from rgbtrack.models.inputs import pair_inputs
from rgbtrack.models.refiner import apply_refine
from rgbtrack.render.base import Renderer


class _CropNet:
    """A network and how its crop pairs are made (see ModelEntry.inputs)."""

    def __init__(self, model: torch.nn.Module, renderer: Renderer, mesh_id: int, radius: float, inputs: dict,
                 device: str | torch.device = "cpu", batch_size: int = 64):
        self.model = model
        self.renderer = renderer
        self.mesh_id = mesh_id
        self.radius = float(radius)
        self.inputs = dict(inputs)
        self.device = torch.device(device)
        self.batch_size = batch_size

    def crop_inputs(self, rgb: np.ndarray, depth: np.ndarray | None, K: np.ndarray, T: np.ndarray,
                    observed_xyz: bool | None = None):
        """Network inputs (A, B) for hypotheses T (N, 4, 4) and the crop pairs they came from.

        observed_xyz: whether B's xyz comes from ``depth``; None = as the network was trained (zeros for
        RGB-only networks). True feeds depth to an RGB-only network (the "last depth" ablation)."""
        use_xyz = self.inputs["depth_input"] if observed_xyz is None else observed_xyz
        use_depth = depth if use_xyz else None
        pairs = crop_pairs(self.renderer, self.mesh_id, rgb, use_depth, K, T, self.radius,
                           self.inputs["crop_ratio"], self.inputs["crop_size"])
        n = len(T)
        A, B = pair_inputs(
            torch.from_numpy(pairs.rgb_A), torch.from_numpy(pairs.depth_A), torch.from_numpy(pairs.rgb_B),
            None if pairs.depth_B is None else torch.from_numpy(pairs.depth_B), torch.from_numpy(pairs.K_crop),
            torch.as_tensor(T[:, :3, 3], dtype=torch.float32), torch.full((n,), self.radius),
            min_depth=self.inputs["min_depth"], validity=self.inputs["validity"],
        )
        return A.to(self.device), B.to(self.device), pairs


@torch.no_grad()
def refine_step(refiner: PoseRefiner, A: torch.Tensor, B: torch.Tensor, T: np.ndarray,
                radius: torch.Tensor) -> np.ndarray:
    """One refine iteration of hypotheses T (N, 4, 4) whose crop inputs A, B (N, C, S, S) are made;
    radius (N,) metres. Runs in mini-batches of ``refiner.batch_size`` -> (N, 4, 4) float64."""
    inputs, bs = refiner.inputs, refiner.batch_size
    out_T = np.empty_like(np.asarray(T, np.float64))
    for s in range(0, len(T), bs):
        out = refiner.model(A[s : s + bs], B[s : s + bs])
        T_new = apply_refine(torch.as_tensor(T[s : s + bs], dtype=torch.float32, device=refiner.device), out,
                             radius[s : s + bs].to(refiner.device), inputs["rot_rep"], inputs["rot_normalizer"],
                             inputs["trans_rep"])
        out_T[s : s + bs] = T_new.double().cpu().numpy()
    return out_T


class PoseRefiner(_CropNet):
    """RefineNet on hypotheses of one image."""

    @torch.no_grad()
    def refine(self, rgb: np.ndarray, K: np.ndarray, T_cam_obj: np.ndarray, iterations: int,
               depth: np.ndarray | None = None) -> np.ndarray:
        """Refine N poses ``iterations`` times: (N, 4, 4) -> (N, 4, 4) float64.

        rgb: (H, W, 3) uint8, K: (3, 3), depth: (H, W) metres, used only by depth-input networks.
        """
        T = np.asarray(T_cam_obj, np.float64).reshape(-1, 4, 4).copy()
        for _ in range(iterations):
            A, B, _ = self.crop_inputs(rgb, depth, K, T)
            T = refine_step(self, A, B, T, torch.full((len(T),), self.radius))
        return T


class PoseScorer(_CropNet):
    """ScoreNet on the hypotheses of one image, all compared as one group."""

    @torch.no_grad()
    def score(self, rgb: np.ndarray, K: np.ndarray, T_cam_obj: np.ndarray,
              depth: np.ndarray | None = None) -> np.ndarray:
        """Scores (N,) of N hypotheses (N, 4, 4); higher is better."""
        T = np.asarray(T_cam_obj, np.float64).reshape(-1, 4, 4)
        A, B, _ = self.crop_inputs(rgb, depth, K, T)
        return self.model(A, B, group_size=len(T), chunk=self.batch_size)[0].float().cpu().numpy()
