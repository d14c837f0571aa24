"""FoundationPose's pose refiner: a crop pair in, a camera-frame pose update out.

The rotation step is applied on the left (camera frame): ``R+ = dR @ R``. The translation step has two
parametrisations (``trans_rep``):

- "radius" (FoundationPose): ``t+ = t + out * radius``. With depth in the inputs the network can see how
  far off the depth is in metres; from RGB alone it cannot, because the crop is scaled by the hypothesis
  depth, so the same image pair stands for a 5x larger metric step at 1.5 m than at 0.3 m.
- "image" (DeepIM / MegaPose style, scale-invariant, the RGB-only default): the first two outputs move the
  projected centre by ``out_xy * radius / z`` in normalised image coordinates (a fixed fraction of the crop)
  and the third scales the depth, ``z+ = z * exp(out_z * DEPTH_UNIT)``.

``decoded_rotation`` is the one decoding of the raw rotation output, shared by the pose update and the loss.
"""

from dataclasses import dataclass

import torch
from torch import nn

from rgbtrack.geometry.se3 import (
    axis_angle_to_matrix,
    check_shape,
    make_T,
    matrix_to_axis_angle,
    rotation_6d_to_matrix,
)
from rgbtrack.models.inputs import IN_CHANNELS
from rgbtrack.models.trunk import PairEncoder, ResBlock

ROT_REPS = {"axis_angle": 3, "6d": 6}
TRANS_REPS = ("radius", "image")
DEPTH_UNIT = 0.1  # an "image" z output of 1 is a depth ratio of exp(0.1), ~10 %


def _check_trans_rep(trans_rep):
    if trans_rep not in TRANS_REPS:
        raise ValueError(f"trans_rep must be one of {list(TRANS_REPS)}, got {trans_rep!r}")


def _rot_dim(rot_rep):
    if rot_rep not in ROT_REPS:
        raise ValueError(f"rot_rep must be one of {sorted(ROT_REPS)}, got {rot_rep!r}")
    return ROT_REPS[rot_rep]


@dataclass
class RefineOutput:
    """Raw refiner outputs: trans (N, 3) (see trans_rep), rot (N, 3) axis-angle logits or (N, 6) 6D."""

    trans: torch.Tensor
    rot: torch.Tensor


def _head(dim, heads, dropout, out_dim):
    return nn.Sequential(
        nn.TransformerEncoderLayer(dim, heads, dim_feedforward=dim, dropout=dropout, batch_first=True),
        nn.Linear(dim, out_dim),
    )


class RefineNet(nn.Module):
    """Pose refiner: PairEncoder, then a translation and a rotation transformer head, averaged over tokens.

    forward(A (N, C_in, S, S) rendered at the current pose, B (N, C_in, S, S) observed) -> RefineOutput.
    """

    def __init__(
        self,
        width: float = 1.0,
        in_channels: int = IN_CHANNELS,
        rot_rep: str = "axis_angle",
        heads: int = 4,
        dropout: float = 0.0,
        positions: str = "2d",
    ):
        super().__init__()
        rot_dim = _rot_dim(rot_rep)
        self.rot_rep = rot_rep
        self.encoder = PairEncoder(width, in_channels, positions)
        self.trans_head = _head(self.encoder.dim, heads, dropout, 3)
        self.rot_head = _head(self.encoder.dim, heads, dropout, rot_dim)

    def forward(self, A, B) -> RefineOutput:
        tokens = self.encoder(A, B)
        return RefineOutput(trans=self.trans_head(tokens).mean(1), rot=self.rot_head(tokens).mean(1))


FLOW_STRIDE = 4  # the flow head's map is at 1/4 of the crop
FLOW_UNIT = 8.0  # crop pixels per unit of the flow head's raw output


@dataclass
class FlowOutput:
    """The flow head's outputs at 1/FLOW_STRIDE of the crop: flow (N, 2, S/4, S/4) crop pixels from each
    rendered pixel to where it lands in the observed crop; conf (N, S/4, S/4) logits that it is seen there
    and matched within a map pixel."""

    flow: torch.Tensor
    conf: torch.Tensor


def local_correlation(fa: torch.Tensor, fb: torch.Tensor, radius: int) -> torch.Tensor:
    """Mean channel product of fa (N, C, h, w) with fb shifted by every (dx, dy) in [-radius, radius]^2:
    (N, (2 radius + 1)^2, h, w), row-major over (dy, dx); zero where the shift leaves the map."""
    h, w = fa.shape[-2:]
    pb = nn.functional.pad(fb, (radius,) * 4)
    k = 2 * radius + 1
    return torch.stack([(fa * pb[..., dy : dy + h, dx : dx + w]).mean(1) for dy in range(k) for dx in range(k)], 1)


class FlowRefineNet(nn.Module):
    """Dense refiner head (``model.head=flow``): the PairEncoder's joint features at 1/8, upsampled and fused
    with its 1/4 features and, with ``corr_radius`` > 0, with the local correlation of the two crops' own 1/4
    features (how well each rendered pixel matches each observed pixel up to that many map pixels away),
    decoded into a flow field and a per-pixel confidence. The pose update is solved from those
    correspondences (``rgbtrack.models.predictors``), so each pair supervises every pixel.

    forward(A (N, C_in, S, S) rendered at the current pose, B (N, C_in, S, S) observed) -> FlowOutput.
    """

    head = "flow"

    def __init__(self, width: float = 1.0, in_channels: int = IN_CHANNELS, positions: str = "2d", corr_radius: int = 0):
        super().__init__()
        self.encoder = PairEncoder(width, in_channels, positions)
        self.corr_radius = int(corr_radius)
        c4 = self.encoder.encode_pair[0].conv1.in_channels  # the joint 1/4 features' channels
        n_corr = (2 * self.corr_radius + 1) ** 2 if self.corr_radius else 0
        self.up = nn.Sequential(nn.Conv2d(self.encoder.dim, c4, 1), nn.BatchNorm2d(c4), nn.ReLU(inplace=True))
        self.decode = nn.Sequential(nn.Conv2d(2 * c4 + n_corr, c4, 3, padding=1), nn.BatchNorm2d(c4),
                                    nn.ReLU(inplace=True), ResBlock(c4), ResBlock(c4), nn.Conv2d(c4, 3, 1))

    def forward(self, A, B) -> FlowOutput:
        x4, x8 = self.encoder.pair_features(A, B)
        up = nn.functional.interpolate(self.up(x8), size=x4.shape[-2:], mode="bilinear", align_corners=False)
        parts = [up, x4]
        if self.corr_radius:
            fa, fb = x4.chunk(2, 1)  # A's features, then B's
            parts.append(local_correlation(fa, fb, self.corr_radius))
        out = self.decode(torch.cat(parts, 1))
        return FlowOutput(flow=out[:, :2] * FLOW_UNIT, conf=out[:, 2])


def _radius(radius, like):
    """radius: float or (N,) -> (N, 1) or (1, 1) tensor on ``like``'s device and dtype."""
    return torch.as_tensor(radius, dtype=like.dtype, device=like.device).reshape(-1, 1)


def decoded_rotation(out: RefineOutput, rot_rep: str, rot_normalizer: float):
    """The rotation step the network output stands for.

    axis_angle -> (N, 3) rotation vector tanh(rot) * rot_normalizer (radians, each component bounded);
    6d -> (N, 3, 3) matrix by Gram-Schmidt of the two rows.
    """
    rot = check_shape(out.rot, ("N", _rot_dim(rot_rep)), "out.rot")
    if rot_rep == "axis_angle":
        return torch.tanh(rot) * rot_normalizer
    return rotation_6d_to_matrix(rot)


def rotation_step(out: RefineOutput, rot_rep: str, rot_normalizer: float):
    """The rotation step of ``decoded_rotation`` as (N, 3, 3) matrices (what ``apply_refine`` left-multiplies)."""
    dR = decoded_rotation(out, rot_rep, rot_normalizer)
    return axis_angle_to_matrix(dR) if rot_rep == "axis_angle" else dR


def apply_refine(T_cam_obj, out: RefineOutput, radius, rot_rep: str, rot_normalizer: float,
                 trans_rep: str = "radius"):
    """Apply a refiner step in the camera frame: translation per ``trans_rep`` (module doc), R+ = dR @ R.

    T_cam_obj: (N, 4, 4), radius: (N,) or float metres (mesh radius) -> (N, 4, 4). Differentiable.
    """
    _check_trans_rep(trans_rep)
    T = check_shape(T_cam_obj, ("N", 4, 4), "T_cam_obj")
    trans = check_shape(out.trans, (T.shape[0], 3), "out.trans")
    dR = rotation_step(out, rot_rep, rot_normalizer)
    uv, z = refined_centre_depth(T[:, :3, 3], trans, _radius(radius, trans), trans_rep)
    return make_T(dR @ T[:, :3, :3], torch.cat([uv * z, z], 1))


def refined_centre_depth(t, trans, radius, trans_rep: str):
    """Where a translation step moves the object's centre: t (N, 3) metres, trans (N, 3) raw outputs,
    radius (N, 1) -> (uv (N, 2) normalised image coordinates x/z, y/z; z (N, 1) metres).

    The two are what the point-matching loss takes apart (image-plane shift and depth)."""
    if trans_rep == "radius":
        t_new = t + trans * radius
        return t_new[:, :2] / t_new[:, 2:3], t_new[:, 2:3]
    z = t[:, 2:3]
    return t[:, :2] / z + trans[:, :2] * radius / z, z * torch.exp(trans[:, 2:3] * DEPTH_UNIT)


def refine_targets(T_in, T_gt, radius, rot_rep: str, trans_rep: str = "radius"):
    """What ``decoded_rotation`` and ``out.trans`` should equal for ``apply_refine`` to land on T_gt.

    T_in, T_gt: (N, 4, 4) torch, radius: (N,) or float -> trans_target (N, 3) (``(t_gt - t_in) / radius`` for
    "radius"; image shift and log depth ratio for "image") and rot_target: the camera-frame step
    R_gt R_in^T, as a (N, 3) rotation vector in radians for axis_angle (reachable only where every
    component is below the rot_normalizer) or a (N, 3, 3) matrix for 6d.
    """
    _rot_dim(rot_rep)
    _check_trans_rep(trans_rep)
    T_in = check_shape(T_in, ("N", 4, 4), "T_in")
    T_gt = check_shape(T_gt, (T_in.shape[0], 4, 4), "T_gt")
    t_in, t_gt, r = T_in[:, :3, 3], T_gt[:, :3, 3], _radius(radius, T_in)
    if trans_rep == "radius":
        trans_target = (t_gt - t_in) / r
    else:
        z_in, z_gt = t_in[:, 2:3], t_gt[:, 2:3]
        xy = (t_gt[:, :2] / z_gt - t_in[:, :2] / z_in) * z_in / r
        trans_target = torch.cat([xy, torch.log(z_gt / z_in) / DEPTH_UNIT], 1)
    dR = T_gt[:, :3, :3] @ T_in[:, :3, :3].transpose(-1, -2)
    return trans_target, matrix_to_axis_angle(dR) if rot_rep == "axis_angle" else dR
