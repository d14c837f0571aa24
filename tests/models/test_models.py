import math
import re

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.se3 import axis_angle_to_matrix, make_T
from rgbtrack.models import (
    PairEncoder,
    RefineNet,
    RefineOutput,
    ScoreNet,
    apply_refine,
    count_parameters,
    decoded_rotation,
    describe,
    flops_per_pair,
    pair_inputs,
    refine_targets,
    xyz_map,
)
from rgbtrack.models.trunk import sinusoidal_embedding_2d

ROT_NORMALIZER = math.radians(20)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _pair(n, size, channels=6):
    return torch.rand(n, channels, size, size), torch.rand(n, channels, size, size)


def _poses(n, rng):
    """Random input poses and ground truths 15 deg (about a random axis) and a few cm away."""
    T_in = torch.as_tensor(make_T(Rotation.random(n, rng=rng).as_matrix(), rng.normal(size=(n, 3)) * 0.1 + [0, 0, 0.6]))
    axis = rng.normal(size=(n, 3))
    dR = axis_angle_to_matrix(axis / np.linalg.norm(axis, axis=1, keepdims=True) * math.radians(15))
    R_gt = torch.as_tensor(dR) @ T_in[:, :3, :3]
    t_gt = T_in[:, :3, 3] + torch.as_tensor(rng.uniform(-0.03, 0.03, size=(n, 3)))
    return T_in, make_T(R_gt, t_gt)


@pytest.mark.parametrize("rot_rep,rot_dim", [("axis_angle", 3), ("6d", 6)])
def test_refinenet_output_shapes(rot_rep, rot_dim):
    net = RefineNet(width=0.25, rot_rep=rot_rep)
    out = net(*_pair(2, 64))
    assert isinstance(out, RefineOutput)
    assert out.trans.shape == (2, 3) and out.rot.shape == (2, rot_dim)
    assert net.encoder(*_pair(2, 64)).shape == (2, 64, net.encoder.dim) and net.encoder.dim == 128


def test_scorenet_output_shape_and_group_check():
    net = ScoreNet(width=0.25)
    assert net(*_pair(6, 64), group_size=3).shape == (2, 3)
    with pytest.raises(ValueError, match="groups of 4"):
        net(*_pair(6, 64), group_size=4)
    # Bounded chunks of pairs through the per-pair layers give the same logits in eval mode.
    net.eval()
    A, B = _pair(6, 64)
    with torch.no_grad():  # other batch sizes may take other kernels: equal up to rounding, not bit for bit
        torch.testing.assert_close(net(A, B, group_size=6, chunk=4), net(A, B, group_size=6), atol=1e-4, rtol=1e-4)


def test_crop_size_not_divisible_by_8_raises():
    with pytest.raises(ValueError, match="60x60"):
        RefineNet(width=0.25)(*_pair(1, 60))


def test_unknown_rot_rep_raises():
    with pytest.raises(ValueError, match="rot_rep"):
        RefineNet(width=0.25, rot_rep="quaternion")


@pytest.mark.parametrize("positions", ["1d", "2d"])
def test_positional_code_follows_the_grid_and_is_not_saved(positions):
    enc = PairEncoder(width=0.125, positions=positions).eval()
    with torch.no_grad():
        assert enc(*_pair(1, 64)).shape == (1, 64, enc.dim)
        tokens = enc(*_pair(1, 256))  # 1024 tokens, more than a 160 crop's 400
    assert tokens.shape == (1, 1024, enc.dim) and torch.isfinite(tokens).all()
    assert enc.pos_embed.shape == (1024, enc.dim)
    assert "pos_embed" not in enc.state_dict()


def test_2d_positional_code_separates_rows_and_columns():
    pe = sinusoidal_embedding_2d(4, 6, 16).reshape(4, 6, 16)
    # The first half of the channels depends on the row only, the second half on the column only.
    torch.testing.assert_close(pe[:, :1, :8].expand(4, 6, 8), pe[..., :8])
    torch.testing.assert_close(pe[:1, :, 8:].expand(4, 6, 8), pe[..., 8:])
    assert len(torch.unique(pe.reshape(24, 16), dim=0)) == 24
    # Lowest frequency: sin(0) = 0, cos(0) = 1 at the origin.
    assert pe[0, 0, 0] == 0 and pe[0, 0, 4] == 1
    with pytest.raises(ValueError, match="divisible by 4"):
        sinusoidal_embedding_2d(2, 2, 6)
    with pytest.raises(ValueError, match="positions"):
        PairEncoder(width=0.125, positions="3d")


@pytest.mark.parametrize("trans_rep", ["radius", "image"])
@pytest.mark.parametrize("radius", [0.08, "per_sample"])
def test_targets_applied_reproduce_gt_axis_angle(radius, trans_rep):
    rng = np.random.default_rng(1)
    T_in, T_gt = _poses(5, rng)
    radius = torch.as_tensor(rng.uniform(0.05, 0.2, size=5)) if radius == "per_sample" else radius
    trans_t, rot_t = refine_targets(T_in, T_gt, radius, "axis_angle", trans_rep)
    assert rot_t.shape == (5, 3) and rot_t.abs().max() < ROT_NORMALIZER
    out = RefineOutput(trans=trans_t, rot=torch.atanh(rot_t / ROT_NORMALIZER))
    torch.testing.assert_close(decoded_rotation(out, "axis_angle", ROT_NORMALIZER), rot_t)
    T_new = apply_refine(T_in, out, radius, "axis_angle", ROT_NORMALIZER, trans_rep)
    torch.testing.assert_close(T_new, T_gt, atol=1e-10, rtol=0)


def test_image_translation_is_scale_invariant():
    """The same relative depth error gives the same target at any distance (what RGB alone can see)."""
    T_in, T_gt = torch.eye(4).repeat(2, 1, 1).double(), torch.eye(4).repeat(2, 1, 1).double()
    T_in[:, 2, 3] = torch.tensor([0.3, 1.5])
    T_gt[:, 2, 3] = T_in[:, 2, 3] * 1.05
    t_img, _ = refine_targets(T_in, T_gt, 0.05, "axis_angle", "image")
    t_rad, _ = refine_targets(T_in, T_gt, 0.05, "axis_angle", "radius")
    torch.testing.assert_close(t_img[0], t_img[1])
    assert t_rad[1, 2] / t_rad[0, 2] == pytest.approx(5.0)


def test_targets_applied_reproduce_gt_6d():
    T_in, T_gt = _poses(5, np.random.default_rng(2))
    radius = 0.1
    trans_t, rot_t = refine_targets(T_in, T_gt, radius, "6d")
    assert rot_t.shape == (5, 3, 3)
    # rotation_6d_to_matrix reads the two 3-vectors as the first two ROWS of R.
    out = RefineOutput(trans=trans_t, rot=rot_t[:, :2, :].reshape(5, 6))
    torch.testing.assert_close(decoded_rotation(out, "6d", ROT_NORMALIZER), rot_t)
    T_new = apply_refine(T_in, out, radius, "6d", ROT_NORMALIZER)
    torch.testing.assert_close(T_new, T_gt, atol=1e-10, rtol=0)


def _plane_case():
    """32x32 crop of a fronto-parallel plane at 0.5 m, principal point off-centre to pin u = col, v = row."""
    n, size, f, z0, radius = 2, 32, 40.0, 0.5, 0.05
    K = torch.tensor([[f, 0.0, 10.0], [0.0, f, 20.0], [0.0, 0.0, 1.0]]).expand(n, 3, 3)
    depth = torch.full((n, size, size), z0)
    t_center = torch.tensor([[0.0, 0.0, z0], [0.0, 0.0, z0 - 0.05]])
    return depth, K, t_center, torch.full((n,), radius), f, z0, radius


def test_xyz_map_plane_values_and_range_cut():
    depth, K, t_center, radius, f, z0, r = _plane_case()
    depth[:, 0, 0] = 0.0  # missing depth
    xyz = xyz_map(depth, K, t_center, radius, min_depth=0.001)
    assert xyz.shape == (2, 3, 32, 32) and xyz.dtype == torch.float32
    # Pixel (row 20, col 10) is the principal point; col 12 lies 2 px to the right (+x).
    torch.testing.assert_close(xyz[0, :, 20, 10], torch.zeros(3))
    torch.testing.assert_close(xyz[0, :, 20, 12], torch.tensor([2 / f * z0 / r, 0.0, 0.0]))
    torch.testing.assert_close(xyz[0, :, 25, 10], torch.tensor([0.0, 5 / f * z0 / r, 0.0]))
    # Second sample: centre 5 cm closer, so the plane sits at z = +1 radius.
    torch.testing.assert_close(xyz[1, :, 20, 10], torch.tensor([0.0, 0.0, 1.0]))
    # |x| / r reaches 2 at 8 px off the principal point (x = 8 / 40 * 0.5 = 0.1 m = 2 radii); that exact
    # boundary pixel is left out since rounding decides it.
    assert (xyz[0, :, 20, 19:] == 0).all() and (xyz[0, 0, 20, 11:18] > 0).all()
    assert (xyz[0, :, 20, :2] == 0).all() and (xyz[0, 0, 20, 3:10] < 0).all()
    assert (xyz[:, :, 0, 0] == 0).all()


def test_pair_inputs_rgb_only():
    depth, K, t_center, radius, *_ = _plane_case()
    depth[0, 20, 10] = 0.0
    rng = np.random.default_rng(3)
    rgb_A = rng.integers(0, 256, size=(2, 32, 32, 3), dtype=np.uint8)
    rgb_B = rng.integers(0, 256, size=(2, 32, 32, 3), dtype=np.uint8)
    A, B = pair_inputs(rgb_A, depth.numpy(), rgb_B, None, K.numpy(), t_center.numpy(), radius.numpy())
    assert A.shape == B.shape == (2, 6, 32, 32) and A.dtype == B.dtype == torch.float32
    torch.testing.assert_close(A[:, :3], torch.as_tensor(rgb_A).permute(0, 3, 1, 2) / 255.0)
    torch.testing.assert_close(A[:, 3:], xyz_map(depth, K, t_center, radius, 0.001))
    assert (B[:, 3:] == 0).all()

    depth_B = depth.clone()
    depth_B[:, :, 15] = 0.0
    _, B = pair_inputs(rgb_A, depth, rgb_B, depth_B, K, t_center, radius)
    torch.testing.assert_close(B[:, 3:], xyz_map(depth_B, K, t_center, radius, 0.001))
    assert (B[:, 3:, :, 15] == 0).all() and (B[:, 3:] != 0).any()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_pair_inputs_keep_device():
    depth, K, t_center, radius, *_ = _plane_case()
    rgb = torch.rand(2, 3, 32, 32, device="cuda")
    A, B = pair_inputs(rgb, depth.cuda(), rgb, None, K.numpy(), t_center, radius)
    assert A.device.type == B.device.type == "cuda"


def test_parameter_counts_match_foundationpose():
    assert 0.9e6 <= count_parameters(RefineNet(width=0.25)) <= 1.5e6
    assert 15e6 <= count_parameters(RefineNet(width=1.0)) <= 19e6


def test_flops_count_attention_and_leave_model_state():
    net = RefineNet(width=0.25).train()
    flops = flops_per_pair(net, 64, 6)
    assert net.training and torch.backends.mha.get_fastpath_enabled()
    # Each head: one encoder layer over T tokens of width d (projections 3d^2 + d^2, two d x d
    # feed-forward layers, QK^T and AV) and a Linear to 3, counted as 2 FLOPs per multiply-add.
    t, d = 64, net.encoder.dim
    layer = 2 * t * (4 * d * d + 2 * d * d) + 2 * 2 * t * t * d
    assert flops - flops_per_pair(net.encoder, 64, 6) == 2 * (layer + 2 * t * d * 3)
    assert re.fullmatch(r"RefineNet: 1\.06M parameters, \d+\.\d\d GFLOPs per pair \(crop 64, 6 channels\)",
                        describe(net, 64, 6))
    with pytest.raises(ValueError, match="group_size"):
        flops_per_pair(ScoreNet(width=0.25), 64, 6)
    assert "groups of 3" in describe(ScoreNet(width=0.25), 64, 6, group_size=3)


def _adam_steps(net, loss_fn, steps: int = 8, may_be_zero: tuple[str, ...] = ()):
    """Adam steps on one fixed batch: finite gradients, every parameter with a gradient moves, the loss falls.

    ``may_be_zero`` names parameters whose gradient is zero in exact arithmetic (in floats it is exactly zero
    on some CPUs, a rounding residue on others): they may or may not move, and nothing else may have a zero
    gradient.
    """
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    params = dict(net.named_parameters())
    before = {k: p.detach().clone() for k, p in params.items()}
    losses = []
    for i in range(steps):
        opt.zero_grad(set_to_none=True)
        loss = loss_fn()
        loss.backward()
        assert torch.isfinite(loss)
        losses.append(float(loss.detach()))
        if i == 0:
            assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in params.values())
            moving = {k for k, p in params.items() if p.grad.count_nonzero() > 0}
            assert set(params) - moving <= set(may_be_zero), sorted(set(params) - moving)
            opt.step()
            # Adam (no weight decay) moves exactly the parameters with a non-zero gradient.
            changed = {k for k, p in params.items() if not torch.equal(before[k], p)}
            assert changed == moving, sorted(changed ^ moving)
        else:
            opt.step()
    assert losses[-1] < losses[0], losses


@pytest.mark.parametrize("rot_rep", ["axis_angle", "6d"])
def test_refinenet_adam_step_through_apply_refine(rot_rep):
    net = RefineNet(width=0.25, rot_rep=rot_rep)
    T_in, T_gt = _poses(2, np.random.default_rng(4))
    T_in, T_gt = T_in.float(), T_gt.float()
    A, B = _pair(2, 64)

    def loss():
        T_new = apply_refine(T_in, net(A, B), 0.1, rot_rep, ROT_NORMALIZER)
        return (T_new - T_gt).square().sum()

    _adam_steps(net, loss)


def test_scorenet_adam_step():
    net = ScoreNet(width=0.25)
    target = torch.tensor([0, 1])
    A, B = _pair(4, 64)

    def loss():
        return torch.nn.functional.cross_entropy(net(A, B, group_size=2), target)

    # A softmax over a group ignores a shift shared by its logits: the logit layer's bias has a zero gradient.
    _adam_steps(net, loss, may_be_zero=("logit.bias",))
