import numpy as np
import pytest
import torch

from rgbtrack.geometry.camera import project_points
from rgbtrack.geometry.crop import box_3d, crop_K, crop_window, warp_to_crop

K = np.array([[500.0, 0.0, 320.0], [0.0, 450.0, 240.0], [0.0, 0.0, 1.0]])


def test_box_3d_known_value():
    K_sq = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    # Centre projects to (370, 240); 0.1 m at 1 m depth is 50 px.
    np.testing.assert_allclose(box_3d(K_sq, np.array([0.1, 0.0, 1.0]), 0.1), [320.0, 190.0, 420.0, 290.0])


def test_box_3d_bounds_the_fronto_parallel_circle_tightly():
    rng = np.random.default_rng(2)
    t = np.concatenate([rng.uniform(-0.3, 0.3, (20, 2)), rng.uniform(0.5, 2.0, (20, 1))], -1)
    radius = rng.uniform(0.02, 0.2, 20)
    box = box_3d(K, t, radius)
    assert box.shape == (20, 4)
    np.testing.assert_allclose(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])  # square
    phi = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    circle = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], -1)
    uv = project_points(t[:, None] + radius[:, None, None] * circle, K)
    assert np.all(uv >= box[:, None, :2] - 1e-9) and np.all(uv <= box[:, None, 2:] + 1e-9)
    # fx > fy: the circle touches the box's left and right edges.
    np.testing.assert_allclose(uv[..., 0].min(1), box[:, 0], atol=1e-9)
    np.testing.assert_allclose(uv[..., 0].max(1), box[:, 2], atol=1e-9)


def test_box_3d_silhouette_of_nearby_sphere_is_slightly_larger():
    # On the optical axis the sphere's image radius is f r / sqrt(z^2 - r^2), above the box's f r / z.
    z, r = 0.5, 0.1
    box = box_3d(K, np.array([0.0, 0.0, z]), r)
    d = np.random.default_rng(3).normal(size=(20000, 3))
    uv = project_points(np.array([0.0, 0.0, z]) + r * d / np.linalg.norm(d, axis=-1, keepdims=True), K)
    half = (box[2] - box[0]) / 2
    assert half == pytest.approx(500.0 * r / z)
    extent = np.abs(uv - [320.0, 240.0]).max()
    assert half < extent <= 500.0 * r / np.sqrt(z**2 - r**2) + 1e-9


def test_box_3d_torch_matches_numpy():
    t = np.array([[0.05, -0.02, 0.8], [0.0, 0.1, 1.5]])
    r = np.array([0.07, 0.12])
    box_t = box_3d(torch.from_numpy(K), torch.from_numpy(t), torch.from_numpy(r))
    np.testing.assert_allclose(box_t.numpy(), box_3d(K, t, r), atol=1e-12)


def test_crop_window_maps_box_edges_to_crop_edges():
    box = np.array([10.0, 20.0, 110.0, 70.0])
    A = crop_window(box, (32, 64))
    corners = A @ np.array([[10.0, 20.0, 1.0], [110.0, 70.0, 1.0]]).T
    np.testing.assert_allclose(corners[:2].T, [[-0.5, -0.5], [63.5, 31.5]])
    # Crop pixel j has its centre at x0 + (j + 0.5) * (x1 - x0) / W.
    centre = np.linalg.inv(A) @ [3.0, 5.0, 1.0]
    np.testing.assert_allclose(centre[:2], [10.0 + 3.5 * 100 / 64, 20.0 + 5.5 * 50 / 32])


def test_crop_K_projection_equals_A_applied_to_full_projection():
    rng = np.random.default_rng(4)
    t = np.array([[0.05, -0.02, 0.8], [0.1, 0.1, 1.5]])
    A = crop_window(box_3d(K, t, 0.1), (160, 160))
    pts = t[:, None] + rng.uniform(-0.05, 0.05, (2, 30, 3))
    uv_full = project_points(pts, K)
    uv_h = np.concatenate([uv_full, np.ones_like(uv_full[..., :1])], -1) @ A.swapaxes(-1, -2)
    np.testing.assert_allclose(project_points(pts, crop_K(K, A)), uv_h[..., :2], atol=1e-9)
    # The crop is centred on the projected pose centre.
    np.testing.assert_allclose(project_points(t[:, None], crop_K(K, A))[:, 0], [[79.5, 79.5]] * 2, atol=1e-9)
    A_t = crop_window(torch.from_numpy(box_3d(K, t, 0.1)), (160, 160))
    np.testing.assert_allclose(crop_K(torch.from_numpy(K), A_t).numpy(), crop_K(K, A), atol=1e-12)


def test_warp_aligned_box_reproduces_slice():
    image = torch.rand(2, 3, 40, 50, generator=torch.Generator().manual_seed(0))
    # Slice [r0:r1, c0:c1] is the box [c0 - 0.5, r0 - 0.5, c1 - 0.5, r1 - 0.5].
    slices = [(5, 25, 7, 37), (12, 32, 20, 50)]  # (r0, r1, c0, c1), both 20 x 30
    box = torch.tensor([[c0 - 0.5, r0 - 0.5, c1 - 0.5, r1 - 0.5] for r0, r1, c0, c1 in slices])
    out = warp_to_crop(image, crop_window(box, (20, 30)), (20, 30))
    for b, (r0, r1, c0, c1) in enumerate(slices):
        torch.testing.assert_close(out[b], image[b, :, r0:r1, c0:c1], atol=1e-5, rtol=0)


def test_warp_one_image_cut_by_many_windows_matches_the_image_repeated():
    image = torch.randint(0, 256, (1, 3, 40, 50), generator=torch.Generator().manual_seed(3), dtype=torch.uint8)
    box = torch.tensor([[3.2, 4.7, 30.1, 28.9], [-6.0, 10.5, 20.0, 44.0], [12.0, 1.0, 49.5, 39.5]])
    A = crop_window(box, (16, 16))
    shared = warp_to_crop(image, A, (16, 16))
    repeated = warp_to_crop(image.repeat(3, 1, 1, 1), A, (16, 16))
    assert shared.shape == (3, 3, 16, 16) and shared.dtype == torch.uint8
    assert torch.equal(shared, repeated)
    assert not torch.equal(shared[0], shared[1])  # each window its own crop


def test_warp_half_resolution_is_2x2_average():
    image = torch.rand(1, 2, 16, 24, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    A = crop_window(torch.tensor([[-0.5, -0.5, 23.5, 15.5]], dtype=torch.float64), (8, 12))
    out = warp_to_crop(image, A, (8, 12))
    torch.testing.assert_close(out, torch.nn.functional.avg_pool2d(image, 2))


def test_warp_nearest_keeps_integer_labels_and_pads_with_zero():
    labels = torch.randint(
        1, 200, (1, 1, 30, 30), generator=torch.Generator().manual_seed(2), dtype=torch.uint8
    )
    box = torch.tensor([[-10.3, 4.1, 17.9, 25.7]])  # scale != 1 and partly left of the image
    out = warp_to_crop(labels, crop_window(box, (40, 40)), (40, 40), mode="nearest")
    assert out.dtype == torch.uint8
    assert set(out.unique().tolist()) <= set(labels.unique().tolist()) | {0}
    assert (out[..., :10] == 0).all()  # crop columns left of x = -0.5
    assert (out[..., 20:] > 0).all()
    A = crop_window(box.double(), (40, 40))[0]
    centre = torch.linalg.inv(A) @ torch.tensor([30.0, 7.0, 1.0], dtype=torch.float64)
    assert out[0, 0, 7, 30] == labels[0, 0, round(float(centre[1])), round(float(centre[0]))]


def test_bad_inputs_raise_readable_errors():
    with pytest.raises(ValueError, match=r"t_cam must have shape \(\.\.\., 3\), got \(2, 4\)"):
        box_3d(K, np.zeros((2, 4)), 0.1)
    with pytest.raises(ValueError, match=r"box must have shape \(\.\.\., 4\), got \(3,\)"):
        crop_window(np.zeros(3), (10, 10))
    with pytest.raises(ValueError, match=r"A must have shape \(2, 3, 3\), got \(1, 3, 3\)"):
        warp_to_crop(torch.zeros(2, 1, 8, 8), torch.eye(3)[None], (4, 4))
    with pytest.raises(ValueError, match=r"image must have shape \(B, C, H, W\), got \(8, 8\)"):
        warp_to_crop(torch.zeros(8, 8), torch.eye(3)[None], (4, 4))
    with pytest.raises(ValueError, match="mode must be"):
        warp_to_crop(torch.zeros(1, 1, 8, 8), torch.eye(3)[None], (4, 4), mode="bicubic")
