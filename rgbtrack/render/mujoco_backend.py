"""MuJoCo's own OpenGL renderer behind the ``Renderer`` interface.

Each mesh becomes a visual-only mocap body of a model built once per ``set_meshes``; a frame sets the
mocap poses (camera frame converted to OpenGL axes, the camera being the world origin), the geom groups
(visibility), colours and lights, then draws into a viewport of the requested size. The projection is set
directly on the scene's GL camera, so any K, including a crop's, renders exactly.
"""

from __future__ import annotations

import io
import math

import cv2
import mujoco
import numpy as np
import trimesh
from PIL import Image

import rgbtrack.render.egl  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from rgbtrack.render.base import MAX_LIGHTS, T_GL_CV, Renderer, gl_frustum
from rgbtrack.render.types import SceneState

HIDDEN_GROUP = 3
DEFAULT_SPECULAR, DEFAULT_SHININESS = 0.2, 0.3
SHADOW_MAP = 2048  # texels per side of the shadow map when shadows are on
_GL_CONTEXT = None


def _gl_context() -> mujoco.GLContext:
    """One EGL context per process: freeing one terminates the EGL display under every other."""
    global _GL_CONTEXT
    if _GL_CONTEXT is None:
        # drawing goes to MuJoCo's offscreen framebuffer (sized by the model); the surface can be tiny
        _GL_CONTEXT = mujoco.GLContext(16, 16)
    return _GL_CONTEXT


def _baked_texture(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, Image.Image]:
    """Turn vertex/face colours into a texture (MuJoCo meshes have no per-vertex colour).

    Every face gets its own texel and its three corners map to that texel's centre: flat colour per face.
    """
    face_rgb = mesh.visual.face_colors[:, :3]
    n = len(mesh.faces)
    side = max(2, math.ceil(math.sqrt(n)))
    img = np.zeros((side * side, 3), np.uint8)
    img[:n] = face_rgb
    rows, cols = np.divmod(np.arange(n), side)
    uv_face = np.stack([(cols + 0.5) / side, 1.0 - (rows + 0.5) / side], axis=1)
    flat = trimesh.Trimesh(
        vertices=mesh.vertices[mesh.faces].reshape(-1, 3),
        faces=np.arange(3 * n).reshape(n, 3),
        process=False,
    )
    uv = np.repeat(uv_face, 3, axis=0)
    flat.visual = trimesh.visual.TextureVisuals(uv=uv)
    return flat, Image.fromarray(img.reshape(side, side, 3))


def _mesh_assets(i: int, mesh: trimesh.Trimesh) -> tuple[dict[str, bytes], str, str]:
    """OBJ (+ PNG) bytes for mesh i and its <asset> and <geom> XML."""
    visual = mesh.visual
    image = None
    rgba = "0.7 0.7 0.7 1"
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.uv is not None:
        image = getattr(visual.material, "image", None)
        if image is None:  # a material colour but no image
            rgba = " ".join(f"{c / 255:.4f}" for c in visual.material.main_color)
    elif visual.kind in ("vertex", "face"):
        colors = visual.face_colors[:, :3]
        if np.ptp(colors, axis=0).max() == 0:
            rgba = " ".join(f"{c / 255:.4f}" for c in colors[0]) + " 1"
        else:
            mesh, image = _baked_texture(mesh)
    v = mesh.vertices
    lines = [f"v {a:.7f} {b:.7f} {c:.7f}" for a, b, c in v]
    if image is not None:
        uv = mesh.visual.uv
        lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in mesh.faces + 1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in mesh.faces + 1]
    assets = {f"m{i}.obj": ("\n".join(lines) + "\n").encode()}
    asset_xml = f'<mesh name="m{i}" file="m{i}.obj" inertia="shell"/>'
    # every geom has its own material, so that specular and shininess can vary per mesh and frame
    material = f'<material name="mat{i}" specular="{DEFAULT_SPECULAR}" shininess="{DEFAULT_SHININESS}"'
    if image is not None:
        buf = io.BytesIO()
        image.convert("RGB").save(buf, format="PNG", compress_level=1)  # decoded once at load: fast beats small
        assets[f"t{i}.png"] = buf.getvalue()
        asset_xml += f'<texture name="t{i}" type="2d" file="t{i}.png"/>{material} texture="t{i}"/>'
        geom_xml = f'<geom type="mesh" mesh="m{i}" material="mat{i}" contype="0" conaffinity="0"/>'
    else:
        asset_xml += f"{material}/>"
        geom_xml = f'<geom type="mesh" mesh="m{i}" material="mat{i}" rgba="{rgba}" contype="0" conaffinity="0"/>'
    return assets, asset_xml, geom_xml


_SPOT, _DIRECTIONAL = mujoco.mjtLightType.mjLIGHT_SPOT, mujoco.mjtLightType.mjLIGHT_DIRECTIONAL


def _fit(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height, width, 3) uint8 RGB from any RGB(A) image (resized when its size differs)."""
    img = np.ascontiguousarray(np.asarray(image, np.uint8)[..., :3])
    if img.shape[:2] != (height, width):
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    return img


class MujocoRenderer(Renderer):
    """Offscreen MuJoCo rendering (EGL). Sizes up to ``max_size`` (width, height) pixels.

    ``shadows=True`` gives lights with ``cast_shadow`` a shadow map (``scripts/bench_render.py`` measures
    the cost); without it no light casts shadows.
    """

    def __init__(self, max_size: tuple[int, int] = (1280, 1024), shadows: bool = False) -> None:
        super().__init__()
        self.max_size = tuple(int(s) for s in max_size)
        self.shadows = bool(shadows)
        self._gl = _gl_context()
        self._gl.make_current()
        self._model = None

    def _load(self, meshes: list[trimesh.Trimesh]) -> None:
        assets: dict[str, bytes] = {}
        asset_xml, body_xml = [], []
        for i, mesh in enumerate(meshes):
            a, ax, gx = _mesh_assets(i, mesh)
            assets.update(a)
            asset_xml.append(ax)
            body_xml.append(f'<body name="b{i}" mocap="true">{gx}</body>')
        lights = "".join(
            f'<light name="l{j}" pos="0 0 0" dir="0 0 -1" directional="false" castshadow="false" '
            f'cutoff="90" exponent="0" diffuse="0 0 0" specular="0.1 0.1 0.1"/>'
            for j in range(MAX_LIGHTS)
        )
        w, h = self.max_size
        xml = f"""<mujoco>
          <compiler inertiafromgeom="false"/>
          <statistic extent="1" center="0 0 0"/>
          <visual>
            <global offwidth="{w}" offheight="{h}" ipd="0"/>
            <quality shadowsize="{SHADOW_MAP if self.shadows else 0}" offsamples="0"/>
            <map znear="{self.near}" zfar="{self.far}"/>
            <headlight active="1" diffuse="0 0 0" specular="0 0 0" ambient="0.3 0.3 0.3"/>
          </visual>
          <asset>{''.join(asset_xml)}</asset>
          <worldbody><camera name="cam" pos="0 0 0" quat="1 0 0 0"/>{lights}{''.join(body_xml)}</worldbody>
        </mujoco>"""
        self._model = mujoco.MjModel.from_xml_string(xml, assets)
        self._data = mujoco.MjData(self._model)
        self._default_rgba = self._model.geom_rgba.copy()
        self._default_mat = np.stack([self._model.mat_specular, self._model.mat_shininess,
                                      self._model.mat_metallic], axis=1)
        # mesh index -> texture id (-1: untextured), for per-scene texture swaps
        self._texid = self._model.mat_texid[self._model.geom_matid][:, mujoco.mjtTextureRole.mjTEXROLE_RGB]
        self._scene = mujoco.MjvScene(self._model, maxgeom=len(meshes) + 8)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = 0
        self._opt.geomgroup[0] = 1
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = 0
        self._mjr = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)

    def _draw(self, state: SceneState, only: int | None, rgb: bool) -> tuple[np.ndarray | None, np.ndarray]:
        m, d = self._model, self._data
        self._gl.make_current()
        # the process's one GL context is shared: another renderer's context may have bound (or freed) its own
        # framebuffer since this one last drew
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        W, H = state.width, state.height
        if W > self.max_size[0] or H > self.max_size[1]:
            raise ValueError(f"image {W}x{H} is larger than the renderer's max_size {self.max_size}")
        T_gl = T_GL_CV @ state.T_cam_mesh
        d.mocap_pos[:] = T_gl[:, :3, 3]
        for q, R in zip(d.mocap_quat, T_gl[:, :3, :3], strict=True):  # (w, x, y, z); scipy costs 0.4 ms a frame
            mujoco.mju_mat2Quat(q, R.reshape(-1))
        visible = state.visible.copy() if only is None else np.arange(len(self.meshes)) == only
        m.geom_group[:] = np.where(visible, 0, HIDDEN_GROUP)
        m.geom_rgba[:] = self._default_rgba if state.rgba is None else state.rgba
        mat = self._default_mat if state.materials is None else state.materials
        mat_ids = m.geom_matid  # geom i has material i
        m.mat_specular[mat_ids], m.mat_shininess[mat_ids], m.mat_metallic[mat_ids] = mat.T
        m.vis.headlight.ambient[:] = state.ambient
        for j in range(MAX_LIGHTS):
            on = j < len(state.lights)
            m.light_active[j] = on
            if on:
                light = state.lights[j]
                p = T_GL_CV[:3, :3] @ light.position
                m.light_pos[j] = p
                aim = T_GL_CV[:3, :3] @ light.target - p
                m.light_dir[j] = aim / max(np.linalg.norm(aim), 1e-9)
                m.light_diffuse[j] = light.color
                m.light_specular[j] = light.color  # highlights in the light's colour; materials scale them
                m.light_type[j] = _DIRECTIONAL if light.directional else _SPOT
                m.light_castshadow[j] = self.shadows and light.cast_shadow
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)  # camera and light poses are not part of mj_kinematics
        mujoco.mjv_updateScene(m, d, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        left, right, bottom, top = gl_frustum(state.K, W, H, self.near)
        for cam in self._scene.camera:
            cam.frustum_center = (left + right) / 2
            cam.frustum_width = (right - left) / 2  # MuJoCo stores the half-width
            cam.frustum_bottom = bottom
            cam.frustum_top = top
            cam.frustum_near = self.near
            cam.frustum_far = self.far
        rect = mujoco.MjrRect(0, 0, W, H)
        mujoco.mjr_render(rect, self._scene, self._mjr)
        zbuf = np.empty((H, W), np.float32)
        color = np.empty((H, W, 3), np.uint8) if rgb else None
        mujoco.mjr_readPixels(color, zbuf, rect, self._mjr)
        n, f = self.near, self.far
        zbuf = zbuf[::-1]
        depth = (n * f / (f - zbuf * (f - n))).astype(np.float32)
        depth[zbuf >= 1.0] = 0.0
        return (None if color is None else np.ascontiguousarray(color[::-1])), depth

    def _set_texture(self, mesh_id: int, image: np.ndarray) -> None:
        m = self._model
        tex = int(self._texid[mesh_id])
        if tex < 0:
            raise ValueError(f"set_texture: mesh {mesh_id} has no texture")
        h, w, c = m.tex_height[tex], m.tex_width[tex], m.tex_nchannel[tex]
        img = _fit(image, w, h)
        if c == 4:
            img = np.concatenate([img, np.full((h, w, 1), 255, np.uint8)], axis=2)
        adr = m.tex_adr[tex]
        m.tex_data[adr : adr + h * w * c] = img.reshape(-1)
        self._gl.make_current()
        mujoco.mjr_uploadTexture(m, self._mjr, tex)

    def close(self) -> None:
        if self._model is not None:
            self._gl.make_current()
            self._mjr.free()
            self._model = None
