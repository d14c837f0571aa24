"""MuJoCo physics of one scene: pool meshes as free bodies on a support plane, dropped, thrown or pushed.

Collision shapes are the meshes' convex hulls (what MuJoCo collides anyway). Bodies can also be driven:
``held`` bodies follow a mocap handle through a weld (a robot carrying the object, with gravity
compensated), ``kinematic`` ones are mocap bodies placed directly (occluder boards that pass through).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from rgbtrack.data.synth.assets import PoolMesh
from rgbtrack.geometry.se3 import make_T


@dataclass
class BodySpec:
    """A body of the scene: which pool mesh, how it moves, and its start.

    Attributes:
        pool_index: index into the pool.
        mode: "free" (physics), "held" (welded to a mocap handle) or "kinematic" (mocap, no collision).
        T_world: (4, 4) initial pose.
        lin_vel, ang_vel: (3,) initial velocities of free bodies, world frame.
    """

    pool_index: int
    mode: str
    T_world: np.ndarray
    lin_vel: np.ndarray | None = None
    ang_vel: np.ndarray | None = None


def _pose_attr(T: np.ndarray) -> str:
    q = Rotation.from_matrix(T[:3, :3]).as_quat(scalar_first=True)
    return f'pos="{" ".join(f"{x:.6f}" for x in T[:3, 3])}" quat="{" ".join(f"{x:.8f}" for x in q)}"'


class PhysicsScene:
    """A compiled MuJoCo model of the bodies, with a floor at z = 0 (world z up)."""

    def __init__(self, pool: list[PoolMesh], bodies: list[BodySpec], timestep: float = 1 / 600,
                 density: float = 400.0) -> None:
        self.bodies = bodies
        assets, world, eq = [], [], []
        for b, spec in enumerate(bodies):
            hull = pool[spec.pool_index].hull
            assets.append(f'<mesh name="h{b}" vertex="{" ".join(f"{x:.6f}" for x in hull.ravel())}"/>')
            geom = f'<geom type="mesh" mesh="h{b}" density="{density}"'
            if spec.mode == "kinematic":
                world.append(f'<body name="b{b}" mocap="true" {_pose_attr(spec.T_world)}>'
                             f'{geom} contype="0" conaffinity="0"/></body>')
                continue
            # held: gravity compensated and collision-free, so the scripted path is what the camera sees
            extra = (' gravcomp="1"', ' contype="0" conaffinity="0"') if spec.mode == "held" else ("", "")
            body = f'<body name="b{b}" {_pose_attr(spec.T_world)}{extra[0]}>'
            world.append(f"{body}<freejoint/>{geom}{extra[1]}/></body>")
            if spec.mode == "held":
                world.append(f'<body name="handle{b}" mocap="true" {_pose_attr(spec.T_world)}/>')
                eq.append(f'<weld body1="handle{b}" body2="b{b}" solref="0.02 1"/>')
        xml = f"""<mujoco>
          <option timestep="{timestep}"/>
          <default><geom friction="0.8 0.01 0.001"/></default>
          <asset>{''.join(assets)}</asset>
          <worldbody><geom name="floor" type="plane" size="5 5 0.1"/>{''.join(world)}</worldbody>
          <equality>{''.join(eq)}</equality>
        </mujoco>"""
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._body_ids = [self.model.body(f"b{b}").id for b in range(len(bodies))]
        self._mocap_ids = {}
        for b, spec in enumerate(bodies):
            name = f"b{b}" if spec.mode == "kinematic" else f"handle{b}" if spec.mode == "held" else None
            if name is not None:
                self._mocap_ids[b] = self.model.body_mocapid[self.model.body(name).id]
        mujoco.mj_forward(self.model, self.data)
        for b, spec in enumerate(bodies):
            if spec.mode == "free":
                dof = self.model.jnt_dofadr[self.model.body_jntadr[self._body_ids[b]]]
                if spec.lin_vel is not None:
                    self.data.qvel[dof : dof + 3] = spec.lin_vel
                if spec.ang_vel is not None:
                    self.data.qvel[dof + 3 : dof + 6] = spec.ang_vel

    def set_target(self, b: int, T_world: np.ndarray) -> None:
        """Move the mocap of a held (its handle) or kinematic body."""
        m = self._mocap_ids[b]
        self.data.mocap_pos[m] = T_world[:3, 3]
        self.data.mocap_quat[m] = Rotation.from_matrix(T_world[:3, :3]).as_quat(scalar_first=True)

    def step(self, seconds: float) -> None:
        for _ in range(max(1, round(seconds / self.model.opt.timestep))):
            mujoco.mj_step(self.model, self.data)

    def poses(self) -> np.ndarray:
        """(B, 4, 4) world poses of the bodies, in the order given."""
        return make_T(self.data.xmat[self._body_ids].reshape(-1, 3, 3), self.data.xpos[self._body_ids])
