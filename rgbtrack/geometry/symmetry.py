"""Object symmetry groups as (S, 4, 4) transforms in metres, as bop_toolkit's get_symmetry_transformations.

A symmetry transform T_obj_obj maps the model onto itself: a pose T_cam_obj is equivalent to
T_cam_obj @ T for every T in the group.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.se3 import check_shape, make_T


def symmetry_transforms(discrete, continuous, max_step_rad=np.pi / 36):
    """All combinations ``T_cont @ T_disc`` of discrete and discretised continuous symmetries.

    discrete: list of (4, 4) transforms (metres), identity excluded; continuous: list of dicts
    {"axis": (3,), "offset": (3,) metres, a point on the axis}; max_step_rad: largest rotation step
    used to discretise each continuous symmetry (default 5 deg, as FoundationPose)
    -> (S, 4, 4) float64, identity first, with
    S = (1 + len(discrete)) * (1 + sum over axes of (steps - 1)), steps = ceil(2 pi / max_step_rad).
    Unlike bop_toolkit, whose max_sym_disc_step is a fraction of the diameter, the step is an angle;
    as in current bop_toolkit, the identity is kept when continuous symmetries exist.
    """
    if not max_step_rad > 0:
        raise ValueError(f"max_step_rad must be positive, got {max_step_rad}")
    T_disc = [np.eye(4)] + [check_shape(T, (4, 4), "discrete symmetry").astype(np.float64) for T in discrete]
    T_cont = [np.eye(4)]
    n_steps = int(np.ceil(2 * np.pi / max_step_rad))
    for sym in continuous:
        axis = check_shape(sym["axis"], (3,), "symmetry axis").astype(np.float64)
        offset = check_shape(sym["offset"], (3,), "symmetry offset").astype(np.float64)
        if not np.linalg.norm(axis) > 0:
            raise ValueError("continuous symmetry axis must be a non-zero vector")
        angles = 2 * np.pi * np.arange(1, n_steps) / n_steps
        R = Rotation.from_rotvec(angles[:, None] * (axis / np.linalg.norm(axis))).as_matrix()
        # Rotate about the axis through `offset`, not through the origin: t = offset - R @ offset.
        T_cont += list(make_T(R, offset - R @ offset))
    return np.stack([Tc @ Td for Td in T_disc for Tc in T_cont])
