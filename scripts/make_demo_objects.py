"""Generates the shipped demo objects: rgbtrack/assets/objects/<name>/<name>.obj + .mtl + .png.

Three small textured objects in metres, centred on the origin, with textures that are deliberately not
symmetric (distinct coloured regions, stripes, big glyphs and arrows) so every rotation can be observed:

    box     a cracker box, 0.06 x 0.09 x 0.035 m (x, y up, z towards the front), one atlas cell per face
    can     a cylinder r 0.033 m, h 0.10 m, axis z, 48 segments, wrapped label + textured caps
    bottle  a mustard-like bottle of revolution (elliptic section), 0.18 m tall, axis z, label + caps

Deterministic (fixed seed). Run from the repository root:

    python scripts/make_demo_objects.py [out=DIR]   (default: the package's objects folder)
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import trimesh
from PIL import Image

from rgbtrack.cli import script_keys
from rgbtrack.data.demo_layout import write_textured_obj

TEX = 512  # texture atlas size, pixels
SEED = 0
FONT = cv2.FONT_HERSHEY_DUPLEX
OUT_DEFAULT = Path(__file__).resolve().parents[1] / "rgbtrack" / "assets" / "objects"


# ----------------------------------------------------------------------------------------------- texture
def px_to_uv(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Atlas pixel coordinates (x right, y down) -> (N, 2) UV (v up, as OBJ/trimesh)."""
    return np.column_stack([np.asarray(x, float) / TEX, 1.0 - np.asarray(y, float) / TEX])


def draw_arrow(img: np.ndarray, tail: tuple[int, int], head: tuple[int, int], color, thickness: int) -> None:
    cv2.arrowedLine(img, tail, head, color, thickness, cv2.LINE_AA, tipLength=0.35)


def draw_glyph(
    img: np.ndarray, text: str, org: tuple[int, int], height_px: int, color, thickness: int
) -> None:
    """Text whose capital letters are about ``height_px`` tall, baseline-left corner at ``org``."""
    (_, h), _ = cv2.getTextSize(text, FONT, 1.0, thickness)
    cv2.putText(img, text, org, FONT, height_px / h, color, thickness, cv2.LINE_AA)


def label_cell(w: int, h: int, bg, fg, accent, glyph: str, rng: np.random.Generator) -> np.ndarray:
    """A printed-label-like cell: background, stripes on one side, a corner disc, a big glyph, an arrow."""
    cell = np.empty((h, w, 3), np.uint8)
    cell[:] = bg
    # diagonal stripes over the right third only
    for k in range(-h, w + h, 18):
        cv2.line(cell, (k, h), (k + h // 2, 0), accent, 5, cv2.LINE_AA)
    cell[:, : 2 * w // 3] = bg
    # a barcode-like block near the bottom-left with random bar widths
    x = 6
    while x < w // 2:
        bw = int(rng.integers(1, 5))
        cell[h - h // 6 : h - 6, x : x + bw] = fg
        x += bw + int(rng.integers(1, 4))
    cv2.circle(cell, (max(w // 8, 6), max(h // 10, 6)), max(min(w, h) // 12, 3), accent, -1, cv2.LINE_AA)
    size = int(0.45 * min(h, 1.4 * w))
    draw_glyph(cell, glyph, (w // 8, h // 2 + size // 2), size, fg, max(size // 10, 2))
    draw_arrow(cell, (w // 2, h - h // 4), (w - w // 6, h // 4), fg, max(min(w, h) // 30, 2))
    cv2.rectangle(cell, (0, 0), (w - 1, h - 1), fg, 2)
    return cell


def disc_cell(size: int, bg, fg, accent, glyph: str) -> np.ndarray:
    """A square cell for a cap: a disc with an off-centre glyph and a radial arrow."""
    cell = np.zeros((size, size, 3), np.uint8)
    cell[:] = fg
    c = size // 2
    cv2.circle(cell, (c, c), c - 2, bg, -1, cv2.LINE_AA)
    cv2.ellipse(cell, (c, c), (c - 10, c - 10), 0, 20, 140, accent, 12, cv2.LINE_AA)
    draw_glyph(cell, glyph, (c - size // 4, c + size // 8), size // 3, fg, max(size // 25, 2))
    draw_arrow(cell, (c, c), (c + int(0.38 * size), c - int(0.1 * size)), accent, max(size // 30, 2))
    return cell


# ----------------------------------------------------------------------------------------------- meshes
def textured(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, atlas: np.ndarray) -> trimesh.Trimesh:
    # white diffuse: trimesh's default (0.4 grey) would darken the texture in renderers that multiply by Kd
    material = trimesh.visual.material.SimpleMaterial(
        image=Image.fromarray(atlas),
        diffuse=(255, 255, 255, 255),
        ambient=(255, 255, 255, 255),
        specular=(30, 30, 30, 255),
    )
    visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    # process=False keeps the duplicated seam vertices that carry distinct UVs
    return trimesh.Trimesh(vertices=vertices, faces=faces, visual=visual, process=False)


def make_box() -> trimesh.Trimesh:
    """Box 0.06 x 0.09 x 0.035 m, 4 vertices per face, each face with its own atlas cell."""
    rng = np.random.default_rng(SEED)  # barcode bar widths
    half = np.array([0.03, 0.045, 0.0175])
    X, Y, Z = np.eye(3)
    # (normal, u axis, v axis) with u x v = normal, so the texture reads unmirrored from outside
    faces_def = {
        "front": (Z, X, Y),
        "back": (-Z, -X, Y),
        "right": (X, -Z, Y),
        "left": (-X, Z, Y),
        "top": (Y, X, -Z),
        "bottom": (-Y, X, Z),
    }
    # atlas cells (x0, y0, x1, y1) in pixels, roughly the aspect ratio of each face
    cells = {
        "front": (0, 0, 200, 300),
        "back": (200, 0, 400, 300),
        "right": (400, 0, 512, 300),
        "left": (0, 300, 112, 512),
        "top": (112, 300, 312, 418),
        "bottom": (112, 418, 312, 512),
    }
    styles = {  # background, foreground, accent, glyph
        "front": ((230, 40, 30), (255, 240, 200), (250, 200, 0), "F"),
        "back": ((30, 90, 200), (255, 255, 255), (255, 120, 0), "B"),
        "right": ((40, 160, 60), (20, 20, 20), (255, 255, 0), "R"),
        "left": ((250, 200, 30), (120, 0, 120), (0, 120, 255), "L"),
        "top": ((140, 40, 160), (255, 255, 255), (0, 220, 120), "T"),
        "bottom": ((90, 90, 90), (255, 230, 0), (255, 60, 60), "K"),
    }
    atlas = np.full((TEX, TEX, 3), 255, np.uint8)
    verts, uvs, tris = [], [], []
    for name, (n, eu, ev) in faces_def.items():
        x0, y0, x1, y1 = cells[name]
        atlas[y0:y1, x0:x1] = label_cell(x1 - x0, y1 - y0, *styles[name][:3], styles[name][3], rng)
        c, a, b = n * half, np.abs(eu) @ half, np.abs(ev) @ half
        base = len(verts)
        # (u-, v-), (u+, v-), (u+, v+), (u-, v+); the v- edge is the cell's bottom row
        for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            verts.append(c + su * a * eu + sv * b * ev)
        inset = 1.5  # pixels, keeps bilinear lookups inside the cell
        uvs.append(
            px_to_uv(
                [x0 + inset, x1 - inset, x1 - inset, x0 + inset],
                [y1 - inset, y1 - inset, y0 + inset, y0 + inset],
            )
        )
        tris += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return textured(np.array(verts), np.array(tris), np.vstack(uvs), atlas)


def revolve(
    profile_r: np.ndarray,
    profile_z: np.ndarray,
    segments: int,
    side_px: tuple[int, int, int, int],
    cap_px: tuple[tuple[int, int, int], tuple[int, int, int]],
    section: tuple[float, float] = (1.0, 1.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed body of revolution around z: side surface + bottom and top cap discs.

    Args:
        profile_r, profile_z: (K,) radius and height of the profile, bottom to top, radius > 0.
        segments: number of angular steps; the seam column is duplicated (u = 0 and u = 1).
        side_px: atlas rectangle (x0, y0, x1, y1) of the side label; v follows the profile's arc length.
        cap_px: ((cx, cy, r) bottom, (cx, cy, r) top) atlas discs of the caps.
        section: (sx, sy) scales of the circular section (elliptic bodies).
    Returns:
        vertices (V, 3), faces (F, 3) wound outwards, uv (V, 2).
    """
    k = len(profile_r)
    theta = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    cos, sin = np.cos(theta) * section[0], np.sin(theta) * section[1]
    # side: ring i (bottom to top) x column j (angle)
    verts = np.stack(
        [np.outer(profile_r, cos), np.outer(profile_r, sin), np.repeat(profile_z[:, None], segments + 1, 1)],
        axis=-1,
    ).reshape(-1, 3)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(profile_r), np.diff(profile_z)))])
    x0, y0, x1, y1 = side_px
    uu = x0 + (x1 - x0) * theta / (2 * np.pi)
    vv = y1 - (y1 - y0) * arc / arc[-1]
    uv = px_to_uv(np.tile(uu, k), np.repeat(vv, segments + 1))
    idx = np.arange(k * (segments + 1)).reshape(k, segments + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = [np.column_stack([a, b, c]), np.column_stack([a, c, d])]
    verts, uvs = [verts], [uv]
    n = len(verts[0])
    for cap, (ring, up) in enumerate(((0, False), (k - 1, True))):
        cx, cy, r = cap_px[cap]
        rim = np.column_stack(
            [profile_r[ring] * cos[:-1], profile_r[ring] * sin[:-1], np.full(segments, profile_z[ring])]
        )
        verts.append(np.vstack([[0.0, 0.0, profile_z[ring]], rim]))
        # flip v on the bottom cap so its glyph reads unmirrored from below
        sgn = 1.0 if up else -1.0
        uvs.append(
            px_to_uv(cx + r * np.r_[0.0, np.cos(theta[:-1])], cy - sgn * r * np.r_[0.0, np.sin(theta[:-1])])
        )
        j = np.arange(segments)
        rim_a, rim_b = n + 1 + j, n + 1 + (j + 1) % segments
        centre = np.full(segments, n)
        faces.append(np.column_stack([centre, rim_a, rim_b] if up else [centre, rim_b, rim_a]))
        n += segments + 1
    return np.vstack(verts), np.vstack(faces), np.vstack(uvs)


def make_can() -> trimesh.Trimesh:
    """Cylinder r 0.033 m, h 0.10 m, 48 segments: wrapped label (top 320 rows), two cap discs below."""
    atlas = np.full((TEX, TEX, 3), 255, np.uint8)
    side = np.empty((320, TEX, 3), np.uint8)
    side[:] = (200, 30, 40)
    side[:40] = (240, 240, 240)  # top band
    side[-40:] = (20, 20, 120)  # bottom band
    side[40:280, 300:380] = (250, 210, 0)  # one vertical block: marks the angle around the axis
    for k in range(0, TEX, 24):  # zig-zag on the top band
        cv2.line(side, (k, 38), (k + 12, 4), (20, 20, 120), 4, cv2.LINE_AA)
    draw_glyph(side, "CAN7", (20, 230), 150, (255, 255, 255), 14)
    draw_arrow(side, (400, 250), (490, 70), (255, 255, 255), 10)
    side[150:170, 380:512] = (30, 170, 70)
    atlas[:320] = side
    atlas[320:512, 0:192] = disc_cell(192, (180, 180, 190), (40, 40, 40), (230, 40, 30), "B")
    atlas[320:512, 192:384] = disc_cell(192, (210, 210, 220), (20, 20, 120), (250, 180, 0), "T")
    h, r = 0.10, 0.033
    v, f, uv = revolve(
        np.full(2, r), np.array([-h / 2, h / 2]), 48, (0, 0, TEX, 320), ((96, 416, 92), (288, 416, 92))
    )
    return textured(v, f, uv, atlas)


def make_bottle() -> trimesh.Trimesh:
    """Mustard-like bottle 0.18 m tall: elliptic body, shoulder, neck and cap; label around the body."""
    # profile (radius, height) bottom to top, metres; smooth body then a taper to the neck and cap
    z_body = np.linspace(0.0, 0.11, 12)
    r_body = 0.032 + 0.003 * np.sin(np.pi * z_body / 0.11)
    t = np.linspace(0.0, 1.0, 9)[1:]
    z_sh, r_sh = 0.11 + 0.035 * t, 0.012 + (0.032 - 0.012) * 0.5 * (1.0 + np.cos(np.pi * t))
    z_top = np.array([0.152, 0.155, 0.157, 0.18])
    r_top = np.array([0.012, 0.015, 0.015, 0.013])
    pz = np.concatenate([z_body, z_sh, z_top]) - 0.09
    pr = np.concatenate([r_body, r_sh, r_top])

    atlas = np.full((TEX, TEX, 3), 255, np.uint8)
    side = np.empty((320, TEX, 3), np.uint8)
    side[:] = (245, 200, 20)  # mustard yellow
    # rows follow the profile's arc length from the top: cap, neck, shoulder, body
    side[:40] = (200, 30, 30)
    side[40:100] = (250, 215, 60)
    lab = side[130:300, 40:300]
    lab[:] = (255, 255, 255)
    cv2.rectangle(lab, (0, 0), (259, 169), (30, 60, 160), 6)
    draw_glyph(lab, "MU", (14, 120), 90, (200, 30, 30), 12)
    draw_arrow(lab, (200, 150), (240, 30), (30, 60, 160), 8)
    for k in range(330, 500, 22):
        cv2.line(side, (k, 300), (k + 40, 110), (200, 120, 0), 6, cv2.LINE_AA)
    cv2.circle(side, (420, 70), 18, (30, 60, 160), -1, cv2.LINE_AA)
    atlas[:320] = side
    atlas[320:512, 0:192] = disc_cell(192, (240, 190, 20), (120, 80, 0), (30, 60, 160), "M")
    atlas[320:512, 192:384] = disc_cell(192, (210, 40, 40), (255, 255, 255), (250, 220, 0), "P")
    v, f, uv = revolve(pr, pz, 40, (0, 0, TEX, 320), ((96, 416, 92), (288, 416, 92)), section=(1.0, 0.7))
    return textured(v, f, uv, atlas)


MAKERS = {"box": make_box, "can": make_can, "bottle": make_bottle}


# ----------------------------------------------------------------------------------------------- checks
def closed_geometry(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh with seam duplicates merged by position only, to test watertightness and winding."""
    m = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=False)
    m.merge_vertices(merge_tex=True, merge_norm=True)
    return m


def check(mesh: trimesh.Trimesh, obj_path: Path) -> None:
    """Raises SystemExit when the geometry is open, wound inwards, or the OBJ reloads without its texture."""
    g = closed_geometry(mesh)
    if not (g.is_watertight and g.is_winding_consistent and g.volume > 0):
        raise SystemExit(f"{obj_path.name}: geometry not closed/outward (watertight={g.is_watertight})")
    back = trimesh.load(obj_path, force="mesh")
    image = getattr(back.visual.material, "image", None)
    uv = getattr(back.visual, "uv", None)
    if (
        image is None
        or uv is None
        or len(uv) != len(back.vertices)
        or len(back.vertices) != len(mesh.vertices)
    ):
        raise SystemExit(f"{obj_path.name}: reloads without its texture or with a different UV count")


def main(argv: list[str]) -> None:
    args = script_keys(argv, {"out": str(OUT_DEFAULT)}, "make_demo_objects", __doc__)
    out = Path(args["out"])
    total = 0
    for name, make in MAKERS.items():
        mesh = make()
        obj_path = write_textured_obj(out / name, mesh, name)
        check(mesh, obj_path)
        size = sum(p.stat().st_size for p in obj_path.parent.iterdir())
        total += size
        ext = mesh.extents
        print(f"{name}: {len(mesh.vertices)} vertices, extents {ext.round(4)} m, {size / 1024:.0f} KiB")
    print(f"total {total / 1024:.0f} KiB in {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
