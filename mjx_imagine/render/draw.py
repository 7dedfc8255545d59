"""Headless drawings of the planar world: frames, imagined ghosts, videos, terrain figures, run plots.

Everything is drawn from the model's own geoms (geom_type, geom_xpos, geom_xmat, geom_size,
geom_rgba) sliced by the x-z plane, so any terrain or robot MJCF draws correctly without OpenGL:

    renderer = Renderer(model, size=(640, 360))
    image = renderer.frame(data.qpos, time=data.time)          # (360, 640, 3) uint8

The rasteriser is numpy: each geom's signed distance is evaluated over its own bounding box of pixels
and blended with antialiased coverage. Static geoms (the floor, obstacles, the finish line) are drawn
once into cached background tiles, so a frame costs only the moving geoms and a few lines of text.
Text comes from matplotlib's FreeType bindings; figures (terrain_figure, run_plot) use matplotlib's
Agg canvas, never pyplot, so nothing here needs a display.
"""

from __future__ import annotations

import collections
import functools
import importlib.util
import math
import os
import pathlib
import sys
import time as _time

import mujoco
import numpy as np

from mjx_imagine import constants

# Colours (RGB in [0, 1]).
BACKGROUND = (0.965, 0.975, 0.99)
TEXT = (0.1, 0.1, 0.12)
EDGE_DARKEN = 0.55  # a geom's outline is its fill colour times this
FITTEST_RGB = (0.58, 0.12, 0.78)  # the fittest imagined robot: opaque, in a colour no geom uses
GHOST_ALPHA = 0.2  # the rest of the imagined population
FOLLOW_AT = 0.4  # the followed x sits at this fraction of the frame's width
WINDOW_WIDTH = 4.0  # m of world across a frame, unless an x-range is given
GROUND_AT = 0.15  # z = 0 sits at this fraction of the frame's height, from the bottom
DRAWN_GROUPS = (0, 1, 2)  # geom groups drawn (MuJoCo's viewer shows these by default)
MIN_HALF_WIDTH = 1.0  # px: thinner geoms are drawn this thick
TILE = 256  # px: background tiles of the static geoms
MAX_TILES = 48

_G = mujoco.mjtGeom
_PLANE, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX = (
    int(_G.mjGEOM_PLANE), int(_G.mjGEOM_SPHERE), int(_G.mjGEOM_CAPSULE), int(_G.mjGEOM_ELLIPSOID),
    int(_G.mjGEOM_CYLINDER), int(_G.mjGEOM_BOX))


# ------------------------------------------------------------------------------------------------
# Rasterising one geom.


def _half_extent(gtype: int, mat: np.ndarray, size: np.ndarray):
    """Half extents (x, z) of the geom's world-aligned bounding box. mat: (..., 3, 3), size: (3,)."""
    if gtype == _SPHERE:
        return size[0] + 0 * mat[..., 0, 0], size[0] + 0 * mat[..., 0, 0]
    if gtype in (_CAPSULE, _CYLINDER):
        r, h = size[0], size[1]
        return np.abs(mat[..., 0, 2]) * h + r, np.abs(mat[..., 2, 2]) * h + r
    # box and ellipsoid (and the box fallback of meshes and height fields)
    return np.abs(mat[..., 0, :]) @ size, np.abs(mat[..., 2, :]) @ size


def _thickness(gtype: int, size) -> float:
    """The geom's smallest half width (m) in a planar slice (planes: unbounded)."""
    if gtype == _PLANE:
        return math.inf
    if gtype in (_SPHERE, _CAPSULE, _CYLINDER):
        return float(size[0])
    return float(min(size[0], size[2]))


def _sdf(gtype: int, pos, mat, size, X, Z) -> np.ndarray:
    """Signed distance (m) from pixel centres to the geom, in its x-z slice through the geom's centre.

    One geom: pos (3,), mat (3, 3), X (1, w), Z (h, 1) -> (h, w). A batch of n poses of one geom:
    pos (n, 3), mat (n, 3, 3), X (n, 1, w), Z (n, h, 1) -> (n, h, w). size: (3,).
    """
    def per_pose(v):  # a per-pose value, broadcast over the pixels
        return v[..., None, None] if np.ndim(v) else v

    dx = X - per_pose(pos[..., 0])
    dz = Z - per_pose(pos[..., 2])
    if gtype == _SPHERE:
        return np.sqrt(dx * dx + dz * dz) - size[0]
    # Local coordinates: local_j = sum_i d_i R[i, j] (the slice has d_y = 0).
    lx = dx * per_pose(mat[..., 0, 0]) + dz * per_pose(mat[..., 2, 0])
    lz = dx * per_pose(mat[..., 0, 2]) + dz * per_pose(mat[..., 2, 2])
    # Planar poses (rotations about y only, the usual case here) have no local y in the slice.
    planar = max(np.max(np.abs(mat[..., 0, 1])), np.max(np.abs(mat[..., 2, 1]))) < 1e-6
    ly = 0.0 if planar else dx * per_pose(mat[..., 0, 1]) + dz * per_pose(mat[..., 2, 1])
    if gtype == _CAPSULE:
        t = np.clip(lz, -size[1], size[1])
        t -= lz
        return np.sqrt(lx * lx + ly * ly + t * t) - size[0]
    if gtype == _CYLINDER:
        dr = np.sqrt(lx * lx + ly * ly) - size[0]
        da = np.abs(lz) - size[1]
        return (np.sqrt(np.maximum(dr, 0) ** 2 + np.maximum(da, 0) ** 2)
                + np.minimum(np.maximum(dr, da), 0))
    if gtype == _ELLIPSOID:
        sx, sy, sz = np.maximum(size, 1e-9)
        k0 = np.sqrt((lx / sx) ** 2 + (ly / sy) ** 2 + (lz / sz) ** 2)
        k1 = np.sqrt((lx / sx ** 2) ** 2 + (ly / sy ** 2) ** 2 + (lz / sz ** 2) ** 2)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)
    if gtype == _PLANE:  # the half space below the plane, cut to the plane's finite size if it has one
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


def _paint(img, x0: float, z1: float, scale: float, shape, rgb, alpha: float,
           outline: float = 1.0) -> None:
    """Blends one geom into img ((h, w, 3) float32 whose top-left pixel corner is world (x0, z1))."""
    gtype, pos, mat, size = shape
    h, w = img.shape[:2]
    if gtype == _PLANE:
        c0, c1, r0, r1 = 0, w, 0, h
    else:
        hx, hz = (float(v) for v in _half_extent(gtype, mat, size))
        pad = 1.5 / scale
        c0 = max(0, math.floor((pos[0] - hx - pad - x0) * scale))
        c1 = min(w, math.ceil((pos[0] + hx + pad - x0) * scale))
        r0 = max(0, math.floor((z1 - pos[2] - hz - pad) * scale))
        r1 = min(h, math.ceil((z1 - pos[2] + hz + pad) * scale))
        if c0 >= c1 or r0 >= r1:
            return
    X = (x0 + (np.arange(c0, c1, dtype=np.float32) + 0.5) / scale)[None, :]
    Z = (z1 - (np.arange(r0, r1, dtype=np.float32) + 0.5) / scale)[:, None]
    d = _sdf(gtype, pos, mat, size, X, Z) * scale  # px
    thickness = _thickness(gtype, size) * scale  # px: the geom's smallest half width in the slice
    if thickness < MIN_HALF_WIDTH:  # keep thin geoms (a finish line seen from afar) visible
        d -= MIN_HALF_WIDTH - thickness
    if thickness < 3 * outline:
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
# Text.


@functools.lru_cache(maxsize=1)
def _font_path() -> str:
    from matplotlib import font_manager

    return font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans"))


@functools.lru_cache(maxsize=8)
def _font(px: int):
    from matplotlib import ft2font

    font = ft2font.FT2Font(_font_path())
    font.set_size(px, 72)
    return font


@functools.lru_cache(maxsize=1024)
def _glyphs(text: str, px: int) -> np.ndarray:
    """Coverage mask (h, w) float32 in [0, 1] of a line of text, px pixels high."""
    font = _font(px)
    font.set_text(text, 0.0)
    font.draw_glyphs_to_bitmap(antialiased=True)
    return np.asarray(font.get_image(), np.float32) / 255.0


def _text(img, text: str, x: int, y: int, px: int = 13, rgb=TEXT, anchor: str = "left") -> None:
    """Draws text with its top at row y, starting (or ending, anchor="right") at column x."""
    if not text:
        return
    mask = _glyphs(text, px)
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


def _rect(img, r0, r1, c0, c1, rgb, alpha=1.0) -> None:
    r0, c0 = max(0, r0), max(0, c0)
    r1, c1 = min(img.shape[0], r1), min(img.shape[1], c1)
    if r0 < r1 and c0 < c1:
        region = img[r0:r1, c0:c1]
        region += (np.asarray(rgb, np.float32) - region) * alpha


def nice_length(span: float) -> float:
    """A round length (1, 2, 2.5 or 5 times a power of ten) close to span."""
    if not span > 0:
        return 1.0
    e = 10.0 ** math.floor(math.log10(span))
    return min((m * e for m in (1, 2, 2.5, 5, 10)), key=lambda v: abs(math.log(v / span)))


# ------------------------------------------------------------------------------------------------
# The renderer.


class Renderer:
    """Draws one world's model at a qpos into (H, W, 3) uint8 frames of a fixed size and scale.

    The camera window is `width` metres wide (or exactly `x_range`) and, unless told otherwise,
    follows the chassis in x: the chassis sits at FOLLOW_AT of the width. z is fixed: z = 0 sits at
    GROUND_AT of the height unless `z_bottom` (the world z of the frame's bottom edge) is given.
    """

    def __init__(self, model: mujoco.MjModel, size: tuple[int, int] = (640, 360), *,
                 width: float = WINDOW_WIDTH, x_range: tuple[float, float] | None = None,
                 z_bottom: float | None = None, groups=DRAWN_GROUPS):
        W, H = int(size[0]), int(size[1])
        if W < 8 or H < 8:
            raise ValueError(f"frame size must be at least 8 x 8 pixels, got {W} x {H}")
        if x_range is not None:
            if not x_range[1] > x_range[0]:
                raise ValueError(f"x_range must be increasing, got {x_range}")
            width = x_range[1] - x_range[0]
        if not width > 0:
            raise ValueError(f"window width must be positive, got {width}")
        self.model = model
        self.size = (W, H)
        self.scale = W / width  # px per metre
        self.x_range = None if x_range is None else (float(x_range[0]), float(x_range[1]))
        self.z_bottom = -GROUND_AT * H / self.scale if z_bottom is None else float(z_bottom)
        self._data = mujoco.MjData(model)
        self._tiles: collections.OrderedDict = collections.OrderedDict()

        body = model.geom_bodyid
        static = model.body_weldid[body] == 0
        mocap = model.body_mocapid[body] >= 0
        visible = (model.geom_rgba[:, 3] > 0) & np.isin(model.geom_group, groups)
        self._static = np.flatnonzero(visible & static & ~mocap)
        self._moving = np.flatnonzero(visible & ~(static & ~mocap))
        # Per geom: the primitive drawn, its size and its centre's offset in the geom frame (meshes,
        # height fields and SDF geoms are drawn as their local bounding box).
        self._table = {}
        for g in np.concatenate([self._static, self._moving]):
            gtype = int(model.geom_type[g])
            if gtype in (_PLANE, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX):
                self._table[g] = (gtype, model.geom_size[g].astype(np.float64), np.zeros(3))
            else:
                self._table[g] = (_BOX, model.geom_aabb[g, 3:].copy(), model.geom_aabb[g, :3].copy())
        # Colour classes of the moving geoms, for the translucent population.
        rgbs = [tuple(np.round(model.geom_rgba[g, :3], 4)) for g in self._moving]
        self._palette = np.array(sorted(set(rgbs)) or [(0.0, 0.0, 0.0)], np.float32)
        self._colour_class = {g: sorted(set(rgbs)).index(c) for g, c in zip(self._moving, rgbs)}
        try:
            self.chassis = model.body("chassis").id
        except KeyError:
            self.chassis = 1 if model.nbody > 1 else 0

        # Static geoms never move: take their poses once, each with its world bounds.
        mujoco.mj_kinematics(model, self._data)
        # Planes last: the ground hides what lies below it (half-buried spheres show as bumps).
        order = sorted(self._static, key=lambda g: model.geom_type[g] == _PLANE)
        self._static_shapes = []  # (shape, (rgb, alpha), world bounds (x0, x1, z0, z1))
        for g in order:
            shape = self._shape(g)
            if shape[0] == _PLANE:
                bounds = (-np.inf, np.inf, -np.inf, np.inf)
            else:
                hx, hz = (float(v) for v in _half_extent(shape[0], shape[2], shape[3]))
                bounds = (shape[1][0] - hx, shape[1][0] + hx, shape[1][2] - hz, shape[1][2] + hz)
            self._static_shapes.append((shape, self._rgba(g), bounds))

    # -- geometry ------------------------------------------------------------------------------

    def _shape(self, g: int):
        gtype, size, offset = self._table[g]
        mat = self._data.geom_xmat[g].reshape(3, 3).copy()
        return gtype, self._data.geom_xpos[g] + mat @ offset, mat, size

    def _rgba(self, g: int):
        rgba = self.model.geom_rgba[g]
        return tuple(float(c) for c in rgba[:3]), float(rgba[3])

    def pose(self, qpos) -> tuple[list, np.ndarray]:
        """The moving geoms at qpos, far (+y) to near, and the chassis's world position (3,)."""
        self._data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self._data)
        geoms = self._moving[np.argsort(-self._data.geom_xpos[self._moving, 1], kind="stable")]
        return [(g, self._shape(g)) for g in geoms], self._data.xpos[self.chassis].copy()

    def chassis_x(self, qpos) -> float:
        self._data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self._data)
        return float(self._data.xpos[self.chassis, 0])

    # -- camera and background -------------------------------------------------------------------

    def window(self, camera_x: float | None) -> tuple[int, int]:
        """(column, row) of the frame's top-left pixel on the world's pixel grid.

        World pixel column c covers x in [c, c + 1) / scale; row r covers z in (-(r + 1), -r] / scale.
        """
        W, H = self.size
        if self.x_range is not None and camera_x is None:
            left = self.x_range[0]
        else:
            left = (camera_x or 0.0) - FOLLOW_AT * W / self.scale
        top = self.z_bottom + H / self.scale
        return round(left * self.scale), round(-top * self.scale)

    def _tile(self, i: int, j: int) -> np.ndarray:
        key = (i, j)
        tile = self._tiles.get(key)
        if tile is not None:
            self._tiles.move_to_end(key)
            return tile
        tile = np.empty((TILE, TILE, 3), np.float32)
        tile[:] = BACKGROUND
        x0, z1 = i * TILE / self.scale, -j * TILE / self.scale
        x1, z0 = x0 + TILE / self.scale, z1 - TILE / self.scale
        for shape, (rgb, alpha), (bx0, bx1, bz0, bz1) in self._static_shapes:
            if bx1 >= x0 - 1 / self.scale and bx0 <= x1 and bz1 >= z0 and bz0 <= z1 + 1 / self.scale:
                _paint(tile, x0, z1, self.scale, shape, rgb, alpha, outline=1.0)
        self._tiles[key] = tile
        if len(self._tiles) > MAX_TILES:
            self._tiles.popitem(last=False)
        return tile

    def background(self, col: int, row: int) -> np.ndarray:
        """The static geoms in the window whose top-left world pixel is (col, row): (H, W, 3) float32."""
        W, H = self.size
        out = np.empty((H, W, 3), np.float32)
        for j in range(math.floor(row / TILE), math.floor((row + H - 1) / TILE) + 1):
            for i in range(math.floor(col / TILE), math.floor((col + W - 1) / TILE) + 1):
                tile = self._tile(i, j)
                c0, r0 = max(col, i * TILE), max(row, j * TILE)
                c1, r1 = min(col + W, (i + 1) * TILE), min(row + H, (j + 1) * TILE)
                out[r0 - row:r1 - row, c0 - col:c1 - col] = \
                    tile[r0 - j * TILE:r1 - j * TILE, c0 - i * TILE:c1 - i * TILE]
        return out

    # -- drawing -------------------------------------------------------------------------------

    def _robot(self, img, col, row, qpos, colour=None, alpha=1.0) -> bool:
        if not np.all(np.isfinite(qpos)):
            return False  # an exploded imagined robot: nothing sensible to draw
        x0, z1 = col / self.scale, -row / self.scale
        shapes, _ = self.pose(qpos)
        for g, shape in shapes:
            rgb, a = self._rgba(g)
            _paint(img, x0, z1, self.scale, shape, rgb if colour is None else colour, a * alpha)
        return True

    def _population(self, img, col, row, ghosts, alpha: float) -> None:
        """Blends a population of translucent robots (ghosts: (p, nq)) into img.

        Order-independent ("weighted blended") transparency: per pixel, the background shows through
        by prod(1 - a_k) and the rest takes the coverage-weighted mean of the ghosts' colours. Each
        geom's signed distance is evaluated for the whole population at once.
        """
        ghosts = np.asarray(ghosts, np.float64)
        ghosts = ghosts[np.all(np.isfinite(ghosts), axis=1)]
        n, G = len(ghosts), len(self._moving)
        if n == 0 or G == 0:
            return
        pos = np.empty((n, G, 3))
        mat = np.empty((n, G, 3, 3))
        for k, q in enumerate(ghosts):
            self._data.qpos[:] = q
            mujoco.mj_kinematics(self.model, self._data)
            pos[k] = self._data.geom_xpos[self._moving]
            mat[k] = self._data.geom_xmat[self._moving].reshape(G, 3, 3)
        H, W = img.shape[:2]
        s = self.scale
        x0, z1, pad = col / s, -row / s, 1.5 / s
        layers = []
        for j, g in enumerate(self._moving):
            gtype, size, offset = self._table[g]
            M = mat[:, j]
            P = pos[:, j] + M @ offset
            hx, hz = _half_extent(gtype, M, size)
            c0 = np.floor((P[:, 0] - hx - pad - x0) * s).astype(np.int64)
            c1 = np.ceil((P[:, 0] + hx + pad - x0) * s).astype(np.int64)
            r0 = np.floor((z1 - P[:, 2] - hz - pad) * s).astype(np.int64)
            r1 = np.ceil((z1 - P[:, 2] + hz + pad) * s).astype(np.int64)
            seen = (c1 > 0) & (c0 < W) & (r1 > 0) & (r0 < H) & (c1 - c0 < 4 * W) & (r1 - r0 < 4 * H)
            if seen.any():
                layers.append((g, gtype, size, P[seen], M[seen], c0[seen], r0[seen],
                               int((c1 - c0)[seen].max()), int((r1 - r0)[seen].max())))
        if not layers:
            return
        # Accumulate over the union of the ghosts' boxes only.
        R0 = max(0, min(int(g[6].min()) for g in layers))
        C0 = max(0, min(int(g[5].min()) for g in layers))
        R1 = min(H, max(int(g[6].max()) + g[8] for g in layers))
        C1 = min(W, max(int(g[5].max()) + g[7] for g in layers))
        trans = np.ones((R1 - R0, C1 - C0), np.float32)
        weight = np.zeros((len(self._palette), R1 - R0, C1 - C0), np.float32)
        for g, gtype, size, P, M, c0, r0, wb, hb in layers:
            X = (x0 + (c0[:, None, None] + np.arange(wb)[None, None, :] + 0.5) / s).astype(np.float32)
            Z = (z1 - (r0[:, None, None] + np.arange(hb)[None, :, None] + 0.5) / s).astype(np.float32)
            a = _sdf(gtype, P.astype(np.float32), M.astype(np.float32), size.astype(np.float32), X, Z)
            a *= -s
            a += 0.5
            np.clip(a, 0.0, 1.0, out=a)
            a *= np.float32(alpha * self.model.geom_rgba[g, 3])
            w = weight[self._colour_class[g]]
            for k in range(len(P)):
                ra, ca = max(int(r0[k]), R0), max(int(c0[k]), C0)
                rb, cb = min(int(r0[k]) + hb, R1), min(int(c0[k]) + wb, C1)
                if ra >= rb or ca >= cb:
                    continue
                ak = a[k, ra - r0[k]:rb - r0[k], ca - c0[k]:cb - c0[k]]
                trans[ra - R0:rb - R0, ca - C0:cb - C0] *= 1.0 - ak
                w[ra - R0:rb - R0, ca - C0:cb - C0] += ak
        total = weight.sum(axis=0)
        mean = np.tensordot(weight, self._palette, axes=(0, 0)) / np.maximum(total, 1e-6)[..., None]
        region = img[R0:R1, C0:C1]
        region *= trans[..., None]
        region += mean * (1.0 - trans)[..., None]

    def draw(self, qpos=None, *, camera_x: float | None = None, ghosts=None, fittest: int | None = None,
             ghost_alpha: float = GHOST_ALPHA) -> np.ndarray:
        """The world as (H, W, 3) float32 in [0, 1]: terrain, then ghosts, then the robot at qpos.

        qpos: (nq,) or None (no robot); ghosts: (p, nq) drawn translucent, except ghosts[fittest],
        drawn opaque in FITTEST_RGB; camera_x: world x at FOLLOW_AT of the width (default: the
        chassis of qpos, else of the fittest ghost, else the x-range or 0).
        """
        if camera_x is None and self.x_range is None:
            if qpos is not None and np.all(np.isfinite(qpos)):
                camera_x = self.chassis_x(qpos)
            elif ghosts is not None and fittest is not None and np.all(np.isfinite(ghosts[fittest])):
                camera_x = self.chassis_x(ghosts[fittest])
        col, row = self.window(camera_x)
        img = self.background(col, row)
        if ghosts is not None:
            ghosts = np.asarray(ghosts)
            rest = np.ones(len(ghosts), bool)
            if fittest is not None:
                rest[fittest] = False
            self._population(img, col, row, ghosts[rest], ghost_alpha)
            if fittest is not None:
                self._robot(img, col, row, ghosts[fittest], colour=FITTEST_RGB)
        if qpos is not None:
            self._robot(img, col, row, qpos)
        return img

    def annotate(self, img, *, time: float | None = None, label: str = "", scale_bar: bool = True,
                 px: int | None = None) -> None:
        """Adds the label and the real time (top left) and a scale bar (top right) to a drawn image."""
        W, H = self.size
        px = px or max(9, min(16, H // 18))
        pad = max(4, px // 2)
        line = "   ".join(s for s in (label, "" if time is None else f"t = {time:.2f} s") if s)
        _text(img, line, pad, pad, px)
        if scale_bar:
            length = nice_length(0.15 * W / self.scale)
            bar = round(length * self.scale)
            c1 = W - pad
            c0 = c1 - bar
            r = pad + px + 4
            _rect(img, r, r + 3, c0, c1, TEXT)
            _rect(img, r - 4, r + 3, c0, c0 + 2, TEXT)
            _rect(img, r - 4, r + 3, c1 - 2, c1, TEXT)
            _text(img, f"{length:g} m", c1, pad, px, anchor="right")

    def frame(self, qpos=None, *, time: float | None = None, label: str = "",
              camera_x: float | None = None, ghosts=None, fittest: int | None = None) -> np.ndarray:
        """One annotated frame: (H, W, 3) uint8. See draw() for the arguments."""
        img = self.draw(qpos, camera_x=camera_x, ghosts=ghosts, fittest=fittest)
        self.annotate(img, time=time, label=label)
        return to_uint8(img)

    def project(self, x: float, z: float, camera_x: float | None = None) -> tuple[float, float]:
        """(column, row) in the frame (fractional pixels) of world point (x, z) for this camera."""
        col, row = self.window(camera_x)
        return x * self.scale - col, -z * self.scale - row


def to_uint8(img: np.ndarray) -> np.ndarray:
    """(H, W, 3) float in [0, 1] -> uint8 (img is used as scratch space)."""
    img *= 255.0
    img += 0.5
    np.clip(img, 0.0, 255.0, out=img)
    return img.astype(np.uint8)


def render_frame(model: mujoco.MjModel, qpos, size: tuple[int, int] = (640, 360), *,
                 time: float | None = None, x_range: tuple[float, float] | None = None,
                 label: str = "") -> np.ndarray:
    """One frame of model at qpos: (H, W, 3) uint8 (a new Renderer each call; reuse one for videos)."""
    return Renderer(model, size, x_range=x_range).frame(qpos, time=time, label=label)


# ------------------------------------------------------------------------------------------------
# The imagination above the real world.


class Stacked:
    """Frames of two panels of one width and scale: the imagination on top, the real world below, as
    the paper stacks its imaginary world directly above the real one. Both follow one camera x."""

    def __init__(self, real_model, imagined_model, size: tuple[int, int] = (640, 480), *,
                 width: float = WINDOW_WIDTH):
        W, H = int(size[0]), int(size[1])
        self.size = (W, H)
        self.top = H // 2
        self.imagined = Renderer(imagined_model, (W, self.top), width=width)
        self.real = Renderer(real_model, (W, H - self.top), width=width)

    def frame(self, qpos, ghosts=None, fittest=None, *, time=None, camera_x=None,
              imagined_label: str | None = None) -> np.ndarray:
        """qpos: (nq,) real; ghosts: (p, nq) imagined or None -> (H, W, 3) uint8."""
        if camera_x is None:
            camera_x = self.real.chassis_x(qpos)
        upper = self.imagined.draw(None, camera_x=camera_x, ghosts=ghosts, fittest=fittest)
        if imagined_label is None:
            imagined_label = ("imagination: none this move" if ghosts is None else
                              f"imagination: {len(ghosts)} robots, fittest in purple")
        self.imagined.annotate(upper, label=imagined_label, scale_bar=False)
        lower = self.real.draw(qpos, camera_x=camera_x)
        self.real.annotate(lower, label="real world", time=time)
        _rect(upper, self.top - 2, self.top, 0, self.size[0], TEXT)
        return to_uint8(np.concatenate([upper, lower], axis=0))


def _has_ffmpeg() -> bool:
    return importlib.util.find_spec("imageio_ffmpeg") is not None


class _GifWriter:
    """Streams frames into a GIF (each frame its own palette), so memory does not grow with length."""

    def __init__(self, path: pathlib.Path, fps: int):
        self._fp = open(path, "wb")
        self._duration = round(1000 / fps)
        self._first = True

    def append(self, frame: np.ndarray) -> None:
        from PIL import GifImagePlugin, Image

        im = Image.fromarray(frame).quantize(256, method=Image.Quantize.FASTOCTREE,
                                             dither=Image.Dither.NONE)
        if self._first:
            header, _ = GifImagePlugin.getheader(im, info={"loop": 0, "duration": self._duration})
            for chunk in header:
                self._fp.write(chunk)
            self._first = False
        for chunk in GifImagePlugin.getdata(im, duration=self._duration, include_color_table=True):
            self._fp.write(chunk)

    def close(self) -> None:
        self._fp.write(b";")
        self._fp.close()


class _Mp4Writer:
    def __init__(self, path: pathlib.Path, fps: int):
        import imageio.v2 as iio2

        self._writer = iio2.get_writer(str(path), format="FFMPEG", fps=fps, codec="libx264",
                                       quality=7, macro_block_size=2, pixelformat="yuv420p")

    def append(self, frame: np.ndarray) -> None:
        self._writer.append_data(frame)

    def close(self) -> None:
        self._writer.close()


class _Progress:
    """A one-line progress report on stderr: redrawn in place on a terminal, every 10% otherwise."""

    def __init__(self, what: str, total: int, stream=None):
        self.what, self.total = what, max(1, total)
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0
        self._start = _time.perf_counter()

    def update(self, done: int) -> None:
        pct = 100 * done // self.total
        if self.tty:
            if pct != self._last or done == self.total:
                print(f"\r{self.what}: frame {done}/{self.total} ({pct}%)", end="",
                      file=self.stream, flush=True)
        elif pct // 10 != self._last // 10 or done == self.total:
            print(f"{self.what}: frame {done}/{self.total} ({pct}%)", file=self.stream, flush=True)
        self._last = pct

    def done(self) -> None:
        secs = _time.perf_counter() - self._start
        end = "\n" if self.tty else ""
        print(f"{end}{self.what}: done in {secs:.1f} s", file=self.stream, flush=True)


class VideoRecorder:
    """Collects the real robot's moves (and each planning cycle's final imagined generation) and, on
    close(), renders them at FRAME_RATE frames per second of simulated time into run.mp4 (imageio's
    ffmpeg plugin, when imageio-ffmpeg is installed) or else run.gif.

    path: an output directory (the file is run.mp4 / run.gif inside it) or a file name whose suffix
    is replaced by the format actually written (".gif" asks for a GIF even when ffmpeg exists).
    every: keep only every N-th move (the first move is always kept). Moves are stored as qpos
    arrays (float32) and drawn at close(), so recording costs the planner almost nothing.
    """

    def __init__(self, real_model: mujoco.MjModel, imagined_model: mujoco.MjModel, path, every: int = 1,
                 size: tuple[int, int] = (640, 480), *, width: float = WINDOW_WIDTH, progress=True):
        if int(every) < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        W, H = int(size[0]), int(size[1])
        if W < 16 or H < 16:
            raise ValueError(f"video size must be at least 16 x 16 pixels, got {W} x {H}")
        self.size = (W + W % 2, H + H % 2)  # H.264 wants even sides
        self.real_model, self.imagined_model = real_model, imagined_model
        self.every = int(every)
        self.width = width
        self.progress = progress
        self.requested = pathlib.Path(path)
        self.path: pathlib.Path | None = None  # what close() wrote
        self._moves: list[tuple] = []
        self._count = 0

    @property
    def moves(self) -> int:
        """Moves kept so far."""
        return len(self._moves)

    @property
    def frames(self) -> int:
        """Frames the video will have."""
        return sum(len(m[0]) for m in self._moves)

    def add_move(self, real_frames, ghost_frames=None, fittest: int | None = None, t0: float = 0.0):
        """real_frames: (50, nq) real qpos; ghost_frames: (p, 50, nq) imagined qpos or None; fittest:
        the winner's index in ghost_frames; t0: real time (s) at the move's start."""
        keep = self._count % self.every == 0
        self._count += 1
        if not keep:
            return
        real = np.asarray(real_frames, np.float32)
        if real.ndim != 2 or real.shape[1] != self.real_model.nq:
            raise ValueError(f"real_frames must be (frames, {self.real_model.nq}), got {real.shape}")
        ghosts = None
        if ghost_frames is not None:
            ghosts = np.asarray(ghost_frames, np.float32)
            if ghosts.ndim != 3 or ghosts.shape[1] != real.shape[0] or \
                    ghosts.shape[2] != self.imagined_model.nq:
                raise ValueError(f"ghost_frames must be (p, {real.shape[0]}, "
                                 f"{self.imagined_model.nq}), got {ghosts.shape}")
            if fittest is not None and not 0 <= int(fittest) < ghosts.shape[0]:
                raise ValueError(f"fittest {fittest} is not an index of {ghosts.shape[0]} ghosts")
        self._moves.append((real, ghosts, None if fittest is None else int(fittest), float(t0)))

    def _target(self) -> tuple[pathlib.Path, str]:
        p = self.requested
        if p.suffix.lower() in (".mp4", ".gif"):
            fmt = "gif" if p.suffix.lower() == ".gif" or not _has_ffmpeg() else "mp4"
            return p.with_suffix("." + fmt), fmt
        fmt = "mp4" if _has_ffmpeg() else "gif"
        return p / f"run.{fmt}", fmt

    def close(self) -> pathlib.Path | None:
        """Renders and writes the video; returns its path (None when no move was recorded)."""
        if self.path is not None or not self._moves:
            return self.path
        target, fmt = self._target()
        target.parent.mkdir(parents=True, exist_ok=True)
        stacked = Stacked(self.real_model, self.imagined_model, self.size, width=self.width)
        total = self.frames
        progress = _Progress(f"video {target.name}", total) if self.progress else None
        tmp = target.with_name(f".{target.stem}.{os.getpid()}.tmp{target.suffix}")
        writer = _Mp4Writer(tmp, constants.FRAME_RATE) if fmt == "mp4" else \
            _GifWriter(tmp, constants.FRAME_RATE)
        done = 0
        camera = None
        last_end = None
        half_window = 0.25 * self.width
        try:
            for real, ghosts, fittest, t0 in self._moves:
                if last_end is None or abs(t0 - last_end) > 1e-6:
                    camera = None  # a skipped stretch: cut, don't pan
                for i, q in enumerate(real):
                    x = stacked.real.chassis_x(q)
                    if not math.isfinite(x):
                        x = camera if camera is not None else 0.0
                    camera = x if camera is None else camera + 0.08 * (x - camera)
                    camera = min(max(camera, x - half_window), x + half_window)
                    g = None if ghosts is None else ghosts[:, i]
                    t = t0 + (i + 1) / constants.FRAME_RATE
                    writer.append(stacked.frame(q, g, fittest, time=t, camera_x=camera))
                    done += 1
                    if progress:
                        progress.update(done)
                last_end = t0 + len(real) / constants.FRAME_RATE
        except BaseException:
            writer.close()
            tmp.unlink(missing_ok=True)
            raise
        writer.close()
        os.replace(tmp, target)
        if progress:
            progress.done()
        self.path = target
        return target

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if exc[0] is None:
            self.close()


# ------------------------------------------------------------------------------------------------
# Figures.


def _check_out(out_path) -> pathlib.Path:
    from mjx_imagine.errors import InputError

    out = pathlib.Path(out_path)
    if not out.parent.is_dir():
        raise InputError(f"directory {str(out.parent)!r} does not exist")
    if out.is_dir():
        raise InputError(f"{str(out)!r} is a directory")
    return out


def _save(fig, out: pathlib.Path, dpi: int) -> None:
    """Atomic: write beside the target, then rename."""
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp{out.suffix or '.png'}")
    try:
        fig.savefig(tmp, dpi=dpi, format=(out.suffix[1:] or "png") if out.suffix else "png")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)


def terrain_image(terrain, scale: float = 100.0) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """The whole course with the robot settled at its start: (H, W, 3) uint8 and its world extent
    (x0, x1, z0, z1) in metres, for imshow."""
    from mjx_imagine import world

    model = world.real_world(terrain)
    data = world.start(model)
    tops = [o.z + (o.size[1] if o.shape == "box" else o.size[0]) for o in terrain.obstacles]
    z0, z1 = -0.25, max([1.2] + [t + 0.3 for t in tops])
    x0, x1 = -0.8, terrain.length + 0.6
    W, H = round((x1 - x0) * scale), round((z1 - z0) * scale)
    renderer = Renderer(model, (W, H), x_range=(x0, x1), z_bottom=z0)
    img = renderer.draw(data.qpos)
    return to_uint8(img), (x0, x0 + W / scale, z0, z0 + H / scale)


def terrain_figure(terrains, out_path, *, columns: int = 1, scale: float = 100.0, dpi: int = 100) -> dict:
    """One PNG with one panel per terrain (the five kinds = the paper's Fig. 3), each with the robot at
    its start pose and titled by kind. Returns {"path", "panels", "layout": (rows, columns),
    "size": (width, height) px}."""
    from matplotlib.figure import Figure

    terrains = list(terrains)
    if not terrains:
        raise ValueError("no terrain to draw")
    out = _check_out(out_path)
    columns = max(1, min(int(columns), len(terrains)))
    rows = math.ceil(len(terrains) / columns)
    images = [terrain_image(t, scale) for t in terrains]
    panel_w = max(e[1] - e[0] for _, e in images)
    panel_h = max(e[3] - e[2] for _, e in images)
    inch = 1.6  # inches per metre of course
    fig = Figure(figsize=(columns * (panel_w * inch + 0.6), rows * (panel_h * inch + 0.7)),
                 layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= len(terrains):
            ax.set_axis_off()
            continue
        t, (img, extent) = terrains[k], images[k]
        ax.imshow(img, extent=extent, interpolation="antialiased")
        ax.set_xlim(extent[0], extent[0] + panel_w)
        ax.set_ylim(extent[2], extent[3])
        title = t.kind if not t.name or t.name == t.kind else f"{t.kind}  ({t.name})"
        ax.set_title(f"{title}: {len(t.obstacles)} obstacles, finish at x = {t.length:g} m",
                     fontsize=11, loc="left")
        ax.set_xlabel("x (m)", fontsize=9)
        ax.set_ylabel("z (m)", fontsize=9)
        ax.tick_params(labelsize=8)
    _save(fig, out, dpi)
    w, h = fig.canvas.get_width_height()
    return {"path": out, "panels": len(terrains), "layout": (rows, columns), "size": (w, h)}


def run_plot(run_record: dict, out_path, *, dpi: int = 110) -> dict:
    """From a run.json dict: chassis x over real time with stuck events marked (top), and the winner's
    imagined dx against the real dx per move: a scatter with y = x (bottom left) and per move (bottom
    right). Returns {"path", "moves", "planned", "mean_abs_error"}."""
    from matplotlib.figure import Figure

    out = _check_out(out_path)
    moves = list(run_record.get("moves") or [])
    t = np.array([m["t"] for m in moves], float)
    x = np.array([m["x"] for m in moves], float)
    real_dx = np.array([m["real_dx"] for m in moves], float)
    imagined = np.array([np.nan if m.get("imagined_dx") is None else m["imagined_dx"] for m in moves],
                        float)
    kinds = [m.get("kind", "plan") for m in moves]
    stuck = np.array([bool(m.get("stuck")) for m in moves], bool)
    planned = np.isfinite(imagined)

    fig = Figure(figsize=(10, 7.2), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=(1.0, 1.0), width_ratios=(1.0, 1.6))
    ax_x = fig.add_subplot(grid[0, :])
    ax_s = fig.add_subplot(grid[1, 0])
    ax_m = fig.add_subplot(grid[1, 1])

    terrain = run_record.get("terrain")
    terrain_name = terrain.get("name") or terrain.get("kind") if isinstance(terrain, dict) else terrain
    finished = run_record.get("finished")
    secs = run_record.get("real_seconds")
    state = "finished" if finished else "did not finish" + (
        f" in {secs:g} s" if isinstance(secs, (int, float)) else "")
    fig.suptitle(f"{terrain_name or 'run'} / {run_record.get('algo', '?')}: {state}"
                 + (f" in {secs:g} s of real time" if isinstance(secs, (int, float)) and finished else "")
                 + f", {run_record.get('stuck_events', int(stuck.sum()))} stuck events", fontsize=12)

    # Chassis x over real time, recovery and reverse moves shaded, stuck triggers marked.
    if len(moves):
        x_start = x[0] - real_dx[0] if math.isfinite(x[0] - real_dx[0]) else x[0]
        t_all = np.concatenate([[t[0] - constants.MOVE_SECONDS], t])
        x_all = np.concatenate([[x_start], x])
        ax_x.plot(t_all, x_all, "-o", color="0.25", ms=2.5, lw=1.2, label="chassis x")
        shade = {"recovery": ("tab:orange", "recovery (random) move"),
                 "reverse": ("tab:blue", "reverse move")}
        labelled = set()
        for tm, k in zip(t, kinds):
            if k in shade:
                colour, text = shade[k]
                ax_x.axvspan(tm - constants.MOVE_SECONDS, tm, color=colour, alpha=0.18, lw=0,
                             label=None if k in labelled else text)
                labelled.add(k)
        if stuck.any():
            ax_x.plot(t[stuck], x[stuck], "v", color="tab:red", ms=9, label="stuck rule triggered")
    length = terrain.get("length") if isinstance(terrain, dict) else run_record.get("course_length")
    if isinstance(length, (int, float)):
        if len(moves) and np.nanmax(x) < 0.6 * length:  # far from the line: say where it is
            ax_x.text(0.99, 0.04, f"finish line at x = {length:g} m", transform=ax_x.transAxes,
                      ha="right", fontsize=8, color="#8a7300")
        else:
            ax_x.axhline(length, color="#d9b400", lw=2, label=f"finish line (x = {length:g} m)")
    ax_x.set_xlabel("real time (s)")
    ax_x.set_ylabel("chassis x (m)")
    ax_x.grid(alpha=0.3)
    if ax_x.get_legend_handles_labels()[0]:
        ax_x.legend(loc="upper left", fontsize=8)

    # Imagined vs real dx of the winner, per planned move.
    err = np.abs(imagined[planned] - real_dx[planned])
    mae = float(err.mean()) if err.size else float("nan")
    if planned.any():
        lo = float(min(imagined[planned].min(), real_dx[planned].min()))
        hi = float(max(imagined[planned].max(), real_dx[planned].max()))
        pad = 0.05 * (hi - lo or 1.0)
        ax_s.plot([lo - pad, hi + pad], [lo - pad, hi + pad], "--", color="0.5", lw=1, label="y = x")
        ax_s.scatter(imagined[planned], real_dx[planned], s=16, color="tab:purple", alpha=0.8,
                     label="planned move")
        corr = np.corrcoef(imagined[planned], real_dx[planned])[0, 1] if planned.sum() > 2 else np.nan
        ax_s.set_title(f"mean |imagined - real| = {mae:.3f} m"
                       + (f", r = {corr:.2f}" if np.isfinite(corr) else ""), fontsize=10)
        ax_s.legend(loc="upper left", fontsize=8)
    else:
        ax_s.text(0.5, 0.5, "no planned moves", ha="center", va="center", transform=ax_s.transAxes)
    ax_s.set_xlabel("winner's imagined dx (m)")
    ax_s.set_ylabel("real dx (m)")
    ax_s.grid(alpha=0.3)
    ax_s.set_aspect("equal", adjustable="datalim")

    index = np.arange(1, len(moves) + 1)
    recovery = np.array([k == "recovery" for k in kinds], bool)
    ax_m.bar(index[~recovery], real_dx[~recovery], width=0.8, color="0.65", label="real dx")
    if recovery.any():
        ax_m.bar(index[recovery], real_dx[recovery], width=0.8, color="tab:orange",
                 label="real dx (recovery move)")
    ax_m.plot(index[planned], imagined[planned], "_", color="tab:purple", ms=10, mew=2,
              label="winner's imagined dx")
    ax_m.axhline(constants.STUCK_PIXELS / constants.PIXELS_PER_METRE, color="tab:red", lw=0.8, ls=":",
                 label=f"stuck threshold ({constants.STUCK_PIXELS:g} px of displacement)")
    ax_m.axhline(0, color="0.3", lw=0.8)
    ax_m.set_xlabel("move")
    ax_m.set_ylabel("dx (m)")
    ax_m.grid(alpha=0.3, axis="y")
    ax_m.legend(loc="upper right", fontsize=8)

    _save(fig, out, dpi)
    return {"path": out, "moves": len(moves), "planned": int(planned.sum()), "mean_abs_error": mae}
