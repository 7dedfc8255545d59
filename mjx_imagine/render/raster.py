"""The rasteriser: the planar world drawn into numpy frames, with imagined ghosts.

Everything is drawn from the model's own geoms (geom_type, geom_xpos, geom_xmat, geom_size,
geom_rgba) sliced by the x-z plane, so any terrain or robot MJCF draws correctly without OpenGL:

    renderer = Renderer(model, size=(640, 360))
    image = renderer.frame(data.qpos, time=data.time)          # (360, 640, 3) uint8

Each geom's signed distance is evaluated over its own bounding box of pixels and blended with
antialiased coverage. Static geoms (the floor, obstacles, the finish line) are drawn once into cached
background tiles, so a frame costs only the moving geoms and a few lines of text. Text comes from
matplotlib's FreeType bindings, so nothing here needs a display. Videos are in video.py, figures in
figures.py.
"""

from __future__ import annotations

import collections
import math

import mujoco
import numpy as np

from mjx_imagine.render import shapes
from mjx_imagine.render.shapes import TEXT

# Colours (RGB in [0, 1]).
BACKGROUND = (0.965, 0.975, 0.99)
FITTEST_RGB = (0.58, 0.12, 0.78)  # the fittest imagined robot: opaque, in a colour no geom uses
GHOST_ALPHA = 0.2  # the rest of the imagined population
FOLLOW_AT = 0.4  # the followed x sits at this fraction of the frame's width
WINDOW_WIDTH = 4.0  # m of world across a frame, unless an x-range is given
GROUND_AT = 0.15  # z = 0 sits at this fraction of the frame's height, from the bottom
DRAWN_GROUPS = (0, 1, 2)  # geom groups drawn (MuJoCo's viewer shows these by default)
TILE = 256  # px: background tiles of the static geoms
MAX_TILES = 48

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
            if gtype in shapes.DRAWN_TYPES:
                self._table[g] = (gtype, model.geom_size[g].astype(np.float64), np.zeros(3))
            else:
                self._table[g] = (shapes.BOX, model.geom_aabb[g, 3:].copy(), model.geom_aabb[g, :3].copy())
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
        order = sorted(self._static, key=lambda g: model.geom_type[g] == shapes.PLANE)
        self._static_shapes = []  # (shape, (rgb, alpha), world bounds (x0, x1, z0, z1))
        for g in order:
            shape = self._shape(g)
            if shape[0] == shapes.PLANE:
                bounds = (-np.inf, np.inf, -np.inf, np.inf)
            else:
                hx, hz = (float(v) for v in shapes.half_extent(shape[0], shape[2], shape[3]))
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
                shapes.paint(tile, x0, z1, self.scale, shape, rgb, alpha, outline=1.0)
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
        parts, _ = self.pose(qpos)
        for g, shape in parts:
            rgb, a = self._rgba(g)
            shapes.paint(img, x0, z1, self.scale, shape, rgb if colour is None else colour, a * alpha)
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
            hx, hz = shapes.half_extent(gtype, M, size)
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
            a = shapes.sdf(gtype, P.astype(np.float32), M.astype(np.float32), size.astype(np.float32), X, Z)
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
        shapes.text(img, line, pad, pad, px)
        if scale_bar:
            length = nice_length(0.15 * W / self.scale)
            bar = round(length * self.scale)
            c1 = W - pad
            c0 = c1 - bar
            r = pad + px + 4
            shapes.rect(img, r, r + 3, c0, c1, TEXT)
            shapes.rect(img, r - 4, r + 3, c0, c0 + 2, TEXT)
            shapes.rect(img, r - 4, r + 3, c1 - 2, c1, TEXT)
            shapes.text(img, f"{length:g} m", c1, pad, px, anchor="right")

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
        shapes.rect(upper, self.top - 2, self.top, 0, self.size[0], TEXT)
        return to_uint8(np.concatenate([upper, lower], axis=0))
