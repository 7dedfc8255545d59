"""Drawing primitives of the rasteriser: one geom's signed distance over a box of pixels and its
antialiased paint, text through matplotlib's FreeType bindings (no display), and flat rectangles."""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np

TEXT = (0.1, 0.1, 0.12)
EDGE_DARKEN = 0.55  # a geom's outline is its fill colour times this
MIN_HALF_WIDTH = 1.0  # px: thinner geoms are drawn this thick

_G = mujoco.mjtGeom
PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = (
    int(_G.mjGEOM_PLANE), int(_G.mjGEOM_SPHERE), int(_G.mjGEOM_CAPSULE), int(_G.mjGEOM_ELLIPSOID),
    int(_G.mjGEOM_CYLINDER), int(_G.mjGEOM_BOX))
DRAWN_TYPES = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)


# ------------------------------------------------------------------------------------------------
# Rasterising one geom.


def half_extent(gtype: int, mat: np.ndarray, size: np.ndarray):
    """Half extents (x, z) of the geom's world-aligned bounding box. mat: (..., 3, 3), size: (3,)."""
    if gtype == SPHERE:
        return size[0] + 0 * mat[..., 0, 0], size[0] + 0 * mat[..., 0, 0]
    if gtype in (CAPSULE, CYLINDER):
        r, h = size[0], size[1]
        return np.abs(mat[..., 0, 2]) * h + r, np.abs(mat[..., 2, 2]) * h + r
    # box and ellipsoid (and the box fallback of meshes and height fields)
    return np.abs(mat[..., 0, :]) @ size, np.abs(mat[..., 2, :]) @ size


def thickness(gtype: int, size) -> float:
    """The geom's smallest half width (m) in a planar slice (planes: unbounded)."""
    if gtype == PLANE:
        return math.inf
    if gtype in (SPHERE, CAPSULE, CYLINDER):
        return float(size[0])
    return float(min(size[0], size[2]))


def sdf(gtype: int, pos, mat, size, X, Z) -> np.ndarray:
    """Signed distance (m) from pixel centres to the geom, in its x-z slice through the geom's centre.

    One geom: pos (3,), mat (3, 3), X (1, w), Z (h, 1) -> (h, w). A batch of n poses of one geom:
    pos (n, 3), mat (n, 3, 3), X (n, 1, w), Z (n, h, 1) -> (n, h, w). size: (3,).
    """
    def per_pose(v):  # a per-pose value, broadcast over the pixels
        return v[..., None, None] if np.ndim(v) else v

    dx = X - per_pose(pos[..., 0])
    dz = Z - per_pose(pos[..., 2])
    if gtype == SPHERE:
        return np.sqrt(dx * dx + dz * dz) - size[0]
    # Local coordinates: local_j = sum_i d_i R[i, j] (the slice has d_y = 0).
    lx = dx * per_pose(mat[..., 0, 0]) + dz * per_pose(mat[..., 2, 0])
    lz = dx * per_pose(mat[..., 0, 2]) + dz * per_pose(mat[..., 2, 2])
    # Planar poses (rotations about y only, the usual case here) have no local y in the slice.
    planar = max(np.max(np.abs(mat[..., 0, 1])), np.max(np.abs(mat[..., 2, 1]))) < 1e-6
    ly = 0.0 if planar else dx * per_pose(mat[..., 0, 1]) + dz * per_pose(mat[..., 2, 1])
    if gtype == CAPSULE:
        t = np.clip(lz, -size[1], size[1])
        t -= lz
        return np.sqrt(lx * lx + ly * ly + t * t) - size[0]
    if gtype == CYLINDER:
        dr = np.sqrt(lx * lx + ly * ly) - size[0]
        da = np.abs(lz) - size[1]
        return (np.sqrt(np.maximum(dr, 0) ** 2 + np.maximum(da, 0) ** 2)
                + np.minimum(np.maximum(dr, da), 0))
    if gtype == ELLIPSOID:
        sx, sy, sz = np.maximum(size, 1e-9)
        k0 = np.sqrt((lx / sx) ** 2 + (ly / sy) ** 2 + (lz / sz) ** 2)
        k1 = np.sqrt((lx / sx ** 2) ** 2 + (ly / sy ** 2) ** 2 + (lz / sz ** 2) ** 2)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)
    if gtype == PLANE:  # the half space below the plane, cut to the plane's finite size if it has one
        d = lz + 0 * lx
        if size[0] > 0:
            d = np.maximum(d, np.abs(lx) - size[0])
        return d
    # Boxes: a planar slice is the rectangle (size x, size z); otherwise the 3D distance in the slice.
    qx = np.abs(lx) - size[0]
    qz = np.abs(lz) - size[2]
    if planar:
        inside = np.minimum(np.maximum(qx, qz), 0)
        np.maximum(qx, 0, out=qx)
        np.maximum(qz, 0, out=qz)
        return np.sqrt(qx * qx + qz * qz) + inside
    qy = np.abs(ly) - size[1]
    outside = np.sqrt(np.maximum(qx, 0) ** 2 + np.maximum(qy, 0) ** 2 + np.maximum(qz, 0) ** 2)
    return outside + np.minimum(np.maximum(np.maximum(qx, qy), qz), 0)


def paint(img, x0: float, z1: float, scale: float, shape, rgb, alpha: float,
           outline: float = 1.0) -> None:
    """Blends one geom into img ((h, w, 3) float32 whose top-left pixel corner is world (x0, z1))."""
    gtype, pos, mat, size = shape
    h, w = img.shape[:2]
    if gtype == PLANE:
        c0, c1, r0, r1 = 0, w, 0, h
    else:
        hx, hz = (float(v) for v in half_extent(gtype, mat, size))
        pad = 1.5 / scale
        c0 = max(0, math.floor((pos[0] - hx - pad - x0) * scale))
        c1 = min(w, math.ceil((pos[0] + hx + pad - x0) * scale))
        r0 = max(0, math.floor((z1 - pos[2] - hz - pad) * scale))
        r1 = min(h, math.ceil((z1 - pos[2] + hz + pad) * scale))
        if c0 >= c1 or r0 >= r1:
            return
    X = (x0 + (np.arange(c0, c1, dtype=np.float32) + 0.5) / scale)[None, :]
    Z = (z1 - (np.arange(r0, r1, dtype=np.float32) + 0.5) / scale)[:, None]
    d = sdf(gtype, pos, mat, size, X, Z) * scale  # px
    thick = thickness(gtype, size) * scale  # px: the geom's smallest half width in the slice
    if thick < MIN_HALF_WIDTH:  # keep thin geoms (a finish line seen from afar) visible
        d -= MIN_HALF_WIDTH - thick
    if thick < 3 * outline:
        outline = 0.0  # a thin geom is all fill, no outline
    cover = np.clip(0.5 - d, 0.0, 1.0)
    if not cover.any():
        return
    rgb = np.asarray(rgb, np.float32)
    if outline > 0:
        inner = np.clip(0.5 - d - outline, 0.0, 1.0)[..., None]
        edge = rgb * EDGE_DARKEN
        colour = edge + (rgb - edge) * inner
    else:
        colour = rgb
    region = img[r0:r1, c0:c1]
    region += (colour - region) * (cover * alpha)[..., None]


# ------------------------------------------------------------------------------------------------
# Text. The font and the rendered lines are cached: finding and loading the font takes a while,
# and a video draws the same few labels on every frame.


@functools.lru_cache(maxsize=1)
def font_path() -> str:
    from matplotlib import font_manager

    return font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans"))


@functools.lru_cache(maxsize=8)
def font(px: int):
    from matplotlib import ft2font

    font = ft2font.FT2Font(font_path())
    font.set_size(px, 72)
    return font


@functools.lru_cache(maxsize=1024)
def glyphs(text: str, px: int) -> np.ndarray:
    """Coverage mask (h, w) float32 in [0, 1] of a line of text, px pixels high."""
    face = font(px)
    face.set_text(text, 0.0)
    face.draw_glyphs_to_bitmap(antialiased=True)
    return np.asarray(face.get_image(), np.float32) / 255.0


def text(img, text: str, x: int, y: int, px: int = 13, rgb=TEXT, anchor: str = "left") -> None:
    """Draws text with its top at row y, starting (or ending, anchor="right") at column x."""
    if not text:
        return
    mask = glyphs(text, px)
    h, w = mask.shape
    if anchor == "right":
        x -= w
    r0, c0 = max(0, y), max(0, x)
    r1, c1 = min(img.shape[0], y + h), min(img.shape[1], x + w)
    if r0 >= r1 or c0 >= c1:
        return
    m = mask[r0 - y:r1 - y, c0 - x:c1 - x, None]
    region = img[r0:r1, c0:c1]
    region += (np.asarray(rgb, np.float32) - region) * m


def rect(img, r0, r1, c0, c1, rgb, alpha=1.0) -> None:
    r0, c0 = max(0, r0), max(0, c0)
    r1, c1 = min(img.shape[0], r1), min(img.shape[1], c1)
    if r0 < r1 and c0 < c1:
        region = img[r0:r1, c0:c1]
        region += (np.asarray(rgb, np.float32) - region) * alpha
