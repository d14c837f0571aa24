import numpy as np
import pytest

from rgbtrack.geometry.masks import mask_box, true_runs


def _loop_runs(flags, min_len=1):
    """The runs by a plain loop, as the helpers true_runs replaces computed them."""
    runs, start = [], None
    for i, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = i
        elif not f and start is not None:
            if i - start >= min_len:
                runs.append((start, i))
            start = None
    return runs


def test_mask_box_is_inclusive_pixel_indices():
    m = np.zeros((6, 8), bool)
    m[2, 5] = True
    np.testing.assert_array_equal(mask_box(m), [5, 2, 5, 2])  # one pixel: x0 == x1, y0 == y1
    m[4, 1] = True
    box = mask_box(m)
    assert box.dtype == np.int64 and box.shape == (4,)
    np.testing.assert_array_equal(box, [1, 2, 5, 4])
    # inclusive ends: slicing with x1 + 1, y1 + 1 keeps every inside pixel
    assert m[box[1] : box[3] + 1, box[0] : box[2] + 1].sum() == m.sum()
    m[:, :] = False
    m[0, :] = m[:, -1] = True  # touching the image borders
    np.testing.assert_array_equal(mask_box(m), [0, 0, 7, 5])


def test_mask_box_of_empty_masks_and_other_dtypes():
    assert mask_box(np.zeros((5, 7), bool)) is None
    assert mask_box(np.zeros((5, 7), np.uint8)) is None
    rng = np.random.default_rng(0)
    for _ in range(20):
        m = rng.random((30, 40)) < rng.uniform(0.001, 0.05)
        if not m.any():
            continue
        rows, cols = np.nonzero(m)
        want = [cols.min(), rows.min(), cols.max(), rows.max()]
        for variant in (m, m.astype(np.uint8) * 255, m.astype(np.float32) * 0.5, np.asfortranarray(m)):
            np.testing.assert_array_equal(mask_box(variant), want)
        # a non-contiguous view
        np.testing.assert_array_equal(mask_box(m[:, ::2]), mask_box(np.ascontiguousarray(m[:, ::2])))
    with pytest.raises(ValueError, match=r"mask must have shape \(H, W\)"):
        mask_box(np.zeros((4, 4, 3), bool))


def test_true_runs_matches_a_loop_and_filters_short_runs():
    assert true_runs(np.zeros(0, bool)) == []
    assert true_runs(np.array([True, True, False, True, False, False, True])) == [(0, 2), (3, 4), (6, 7)]
    assert true_runs(np.array([True, False, True, True]), min_len=2) == [(2, 4)]
    assert true_runs(np.ones(4, bool)) == [(0, 4)]
    rng = np.random.default_rng(1)
    for _ in range(50):
        flags = rng.random(rng.integers(1, 40)) < 0.5
        for k in (1, 2, 3):
            runs = true_runs(flags, k)
            assert runs == _loop_runs(flags, k)
            assert all(type(a) is int and type(b) is int for a, b in runs)
    np.testing.assert_equal(true_runs(np.array([0.0, 2.0, 1.0, 0.0])), [(1, 3)])
    with pytest.raises(ValueError, match=r"flags must have shape \(N,\)"):
        true_runs(np.zeros((2, 3), bool))
