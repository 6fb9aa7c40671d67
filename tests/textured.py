"""A procedurally textured box for the texture tests: a 2 × 2 checker label on each face, and its files.

Each face has its own four vertices with uv at texel centres (so vertex colours are whole texels
and nothing samples across the texture's wrap-around seam).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from posekit.types import ObjectModel

COLOR_A = (200, 30, 30)  # top-left and bottom-right cells of the texture
COLOR_B = (30, 40, 210)  # top-right and bottom-left cells
TEXELS = 8  # the texture is TEXELS × TEXELS, each cell TEXELS/2 texels wide
UV_LO, UV_HI = 0.5 / TEXELS, 1.0 - 0.5 / TEXELS  # centres of the first and last texels


def checker_texture() -> np.ndarray:
    """(8, 8, 3) uint8 RGB: cells A B / B A (image rows go down)."""
    half = TEXELS // 2
    cell = (np.arange(TEXELS)[:, None] // half + np.arange(TEXELS)[None, :] // half) % 2
    return np.where(cell[..., None] == 0, np.uint8(COLOR_A), np.uint8(COLOR_B)).astype(np.uint8)


def box_arrays(size_m: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """vertices (24, 3) metres, faces (12, 3) wound outwards and uv (24, 2) of a cube centred at 0.

    On each face u runs along the face's first tangent and v along its second (tangent × tangent =
    outward normal), from UV_LO at one corner to UV_HI at the other.
    """
    verts, faces, uv = [], [], []
    half = size_m / 2
    for axis in range(3):
        for sign in (1.0, -1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            a = np.zeros(3)
            a[(axis + 1) % 3] = 1.0
            b = np.cross(normal, a)
            base = len(verts)
            for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(half * (normal + su * a + sv * b))
                uv.append((UV_LO if su < 0 else UV_HI, UV_LO if sv < 0 else UV_HI))
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(verts), np.array(faces), np.array(uv)


def textured_box(obj_id: int = 1, size_m: float = 0.1) -> ObjectModel:
    verts, faces, uv = box_arrays(size_m)
    return ObjectModel.from_arrays(obj_id, verts, faces, name="label-box", uv=uv, texture=checker_texture())


def write_texture(path: Path, texture: np.ndarray | None = None) -> None:
    cv2.imwrite(str(path), np.ascontiguousarray((checker_texture() if texture is None else texture)[:, :, ::-1]))


def write_ply(path: Path, *, uv_names: tuple[str, str] = ("texture_u", "texture_v"), image: str | None = "box.png"):
    """An ASCII PLY of the box in millimetres as BOP's textured models are (texture image not written)."""
    verts, faces, uv = box_arrays()
    header = ["ply", "format ascii 1.0"]
    if image is not None:
        header.append(f"comment TextureFile {image}")
    header += [f"element vertex {len(verts)}", "property float x", "property float y", "property float z"]
    header += [f"property float {uv_names[0]}", f"property float {uv_names[1]}"]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    rows = [" ".join(f"{c:.6f}" for c in (*(v * 1000.0), *t)) for v, t in zip(verts, uv, strict=True)]
    rows += [f"3 {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(header + rows) + "\n")


def write_obj(path: Path, *, image: str = "box.png", mtl: str = "box.mtl") -> None:
    """An OBJ of the box in millimetres with its MTL naming ``image`` (the image is not written)."""
    verts, faces, uv = box_arrays()
    lines = [f"mtllib {mtl}"]
    lines += [f"v {x * 1000:.6f} {y * 1000:.6f} {z * 1000:.6f}" for x, y, z in verts]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
    lines.append("usemtl label")
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    (path.parent / mtl).write_text(f"newmtl label\nKd 1 1 1\nmap_Kd {image}\n")
