"""The texture of a real YCB mesh: per-vertex UV coordinates and the image, for rendering and colours.

A YCB ``google_16k/textured.obj`` (or ``tsdf/textured.obj``) comes with ``textured.mtl`` and
``texture_map.png``. :func:`load_textured_visual` reads the mesh a second time without merging
vertices (a vertex on a UV seam has one position but two texture coordinates), moves it like the
physics mesh (scale, then the centre-of-mass offset) and decodes the image. The MJCF builder gives
MuJoCo the vertices, faces and ``texcoord`` of this mesh with a 2-D texture material, and
:func:`texture_colors` gives the surface colour of any object-frame point (the texel at its closest
point on the textured surface), which the ICP appearance check uses.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

__all__ = ["TexturedVisual", "load_textured_visual", "texture_colors"]


@dataclass(frozen=True, eq=False)
class TexturedVisual:
    """A textured surface in the object frame.

    Attributes:
        vertices: ``(V, 3)`` m, object frame; faces: ``(F, 3)`` int vertex indices.
        uv: ``(V, 2)`` texture coordinates in [0, 1] (OpenGL convention: v = 0 at the image bottom).
        image: ``(H, W, 3)`` uint8 RGB texture.
        png: the texture encoded as PNG (what MuJoCo is given: exactly the decoded RGB image).
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    image: np.ndarray
    png: bytes

    def __post_init__(self) -> None:
        v, f, uv, im = self.vertices, self.faces, self.uv, self.image
        if v.ndim != 2 or v.shape[1] != 3 or uv.shape != (len(v), 2) or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"TexturedVisual needs vertices (V, 3), uv (V, 2), faces (F, 3); got {v.shape}, "
                             f"{uv.shape}, {f.shape}")
        if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8 or min(im.shape[:2]) < 1:
            raise ValueError(f"TexturedVisual.image must be (H, W, 3) uint8, got {im.shape} {im.dtype}")


def load_textured_visual(mesh_path: str | Path, texture_path: str | Path, scale: float,
                         offset: tuple[float, float, float]) -> TexturedVisual | None:
    """The textured surface of ``mesh_path`` with the image ``texture_path``, moved like the physics
    mesh (``scale``, then ``offset`` m); None, with a warning naming the reason, when the mesh has no
    texture coordinates or the image cannot be decoded (the object is then drawn in grey)."""
    from PIL import Image

    try:
        with Image.open(texture_path) as img:
            image = np.asarray(img.convert("RGB"), dtype=np.uint8)
    except Exception as exc:  # PIL raises several types for unreadable images
        warnings.warn(f"texture {str(texture_path)!r} could not be read ({exc}); the object is drawn in grey",
                      stacklevel=4)
        return None
    mesh = trimesh.load(str(mesh_path), force="mesh", process=False)
    uv = getattr(mesh.visual, "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        warnings.warn(f"mesh {str(mesh_path)!r} has no texture coordinates (vt); {str(texture_path)!r} is not "
                      "applied and the object is drawn in grey", stacklevel=4)
        return None
    vertices = np.asarray(mesh.vertices, np.float64) * scale + np.asarray(offset, np.float64)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return TexturedVisual(vertices=vertices, faces=np.asarray(mesh.faces, np.int64),
                          uv=np.mod(np.asarray(uv, np.float64), 1.0), image=image, png=buffer.getvalue())


def texture_colors(visual: TexturedVisual, points: np.ndarray) -> np.ndarray:
    """``(N, 3)`` RGB in [0, 1] of object-frame surface ``points (N, 3)``: the texel at each point's
    closest point on the textured surface (texture coordinates interpolated over its triangle)."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    mesh = trimesh.Trimesh(visual.vertices, visual.faces, process=False)
    closest, _, tri = trimesh.proximity.closest_point(mesh, points)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], closest)
    uv = np.einsum("nk,nkj->nj", bary, visual.uv[visual.faces[tri]])
    h, w = visual.image.shape[:2]
    col = np.clip((uv[:, 0] * w).astype(np.int64), 0, w - 1)
    row = np.clip(((1.0 - uv[:, 1]) * h).astype(np.int64), 0, h - 1)   # v = 0 is the image's bottom row
    return visual.image[row, col].astype(np.float64) / 255.0
