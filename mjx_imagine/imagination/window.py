"""Obstacle windowing: the imagination holds a fixed number of obstacle slots per shape and fills
them, before each planning cycle, with the terrain's obstacles around the robot.

MJX has no broadphase worth the name: every allowed geom pair is computed at every step, and every
potential contact enters the constraint solver unless the contact caps (config.Physics) bound them.
Within one imagined second only obstacles within reach of the robot can matter, so a window of fixed
size keeps the imagination's model, its compile and its cost the same whatever the course length and
obstacle count. Slot positions and sizes are traced model fields (geom_pos,
geom_size, geom_rbound, geom_aabb): moving the window never recompiles.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjx_imagine.terrain import Obstacle, Terrain
from mjx_imagine.world import OBSTACLE_HALF_DEPTH

# The tumblebot reaches 0.85 m from the chassis centre (half chassis 0.25 m + a 0.6 m leg) and its
# chassis moves at most ~1.5 m in one second (the fastest imagined candidates on flat ground reach
# ~1.3 m), so 2.5 m on each side always holds everything it can touch in one imagined second.
# Another robot's window is its own reach (robot.Robot.reach, from its model) plus the same travel.
HALF_WIDTH = 2.5
REACH = 0.85
MAX_SECOND_TRAVEL = HALF_WIDTH - REACH  # 1.65 m: a candidate moving further would leave the window
SHAPES = ("box", "sphere", "capsule")  # the slots' order: a slot count tuple is (box, sphere[, capsule])


def half_width_for(reach: float) -> float:
    """The window's half-width (m) for a robot reaching `reach` m from its chassis origin."""
    return round(reach + MAX_SECOND_TRAVEL, 6)

# Fixed slot counts per terrain kind, so every seed of a kind compiles to the same program.
SLOTS = {"flat": (0, 0), "rectangles": (24, 0), "spheres": (0, 16), "staircase": (16, 0),
         "alternator": (8, 0)}
PARK_Z = -50.0  # unused slots wait far below the floor, touching nothing
PARK_SIZE = 0.01


def slots_for(terrain: Terrain, half_width: float = HALF_WIDTH) -> tuple[int, ...]:
    """(box, sphere) slots, and a third count for capsules when the course has any: the kind's
    defaults, or more if this terrain needs them somewhere."""
    need = dict.fromkeys(SHAPES, 0)
    for shape in need:
        obs = [o for o in terrain.obstacles if o.shape == shape]
        for c in [o.x for o in obs] + [0.0]:
            need[shape] = max(need[shape], len(select(obs, c, half_width)))
    base = SLOTS.get(terrain.kind, (0, 0))
    slots = (max(base[0], need["box"]), max(base[1], need["sphere"]))
    return slots + (need["capsule"],) if need["capsule"] else slots


def merge_slots(*counts) -> tuple[int, ...]:
    """The slot counts that hold each of `counts` (tuples of 2 or 3)."""
    n = max(len(c) for c in counts)
    merged = tuple(max(c[k] if k < len(c) else 0 for c in counts) for k in range(n))
    return merged if len(merged) == 3 and merged[2] else merged[:2]


def select(obstacles, x: float, half_width: float) -> list[Obstacle]:
    """Obstacles whose x-extent overlaps [x - half_width, x + half_width], nearest first."""
    inside = [o for o in obstacles
              if o.x_extent[1] >= x - half_width and o.x_extent[0] <= x + half_width]
    return sorted(inside, key=lambda o: abs(o.x - x))


def slot_terrain(terrain: Terrain, slots: tuple[int, int]) -> Terrain:
    """The terrain the imagination's model is built from: parked slots instead of the obstacles."""
    boxes = [Obstacle("box", 0.0, PARK_Z, (PARK_SIZE, PARK_SIZE))] * slots[0]
    spheres = [Obstacle("sphere", 0.0, PARK_Z, (PARK_SIZE,))] * slots[1]
    capsules = [Obstacle("capsule", 0.0, PARK_Z, (PARK_SIZE, PARK_SIZE))] * (slots[2] if len(slots) > 2 else 0)
    return dataclasses.replace(terrain, obstacles=tuple(boxes + spheres + capsules))


@dataclasses.dataclass(frozen=True)
class Window:
    """Places a terrain's obstacles into a slotted model's geoms around a given x (fields(x) is a
    pure function of x: the caller keeps the window where it wants it)."""

    terrain: Terrain
    model: mujoco.MjModel
    half_width: float = HALF_WIDTH

    def __post_init__(self):
        types = self.model.geom_type
        ids = [i for i in range(self.model.ngeom) if self.model.geom(i).name.startswith("obstacle")]
        # Frozen: the slots are found once, from the model the window was made for.
        object.__setattr__(self, "box_ids", tuple(i for i in ids if types[i] == mujoco.mjtGeom.mjGEOM_BOX))
        object.__setattr__(self, "sphere_ids", tuple(i for i in ids if types[i] == mujoco.mjtGeom.mjGEOM_SPHERE))
        object.__setattr__(self, "capsule_ids", tuple(i for i in ids if types[i] == mujoco.mjtGeom.mjGEOM_CAPSULE))

    def fits(self, terrain: Terrain) -> bool:
        """Whether this window's slots hold every stretch of `terrain`."""
        need = slots_for(terrain, self.half_width)
        have = (len(self.box_ids), len(self.sphere_ids), len(self.capsule_ids))
        return all(n <= h for n, h in zip(need, have))

    def fields(self, x: float) -> dict[str, np.ndarray]:
        """geom_pos, geom_size, geom_rbound and geom_aabb with the window centred on x."""
        m = self.model
        pos, size = m.geom_pos.copy(), m.geom_size.copy()
        rbound, aabb = m.geom_rbound.copy(), m.geom_aabb.copy()
        for shape, ids in (("box", self.box_ids), ("sphere", self.sphere_ids), ("capsule", self.capsule_ids)):
            chosen = select([o for o in self.terrain.obstacles if o.shape == shape], x, self.half_width)
            for k, g in enumerate(ids):
                filled = k < len(chosen)
                if filled:
                    o = chosen[k]
                    pos[g], dims = (o.x, 0.0, o.z), o.size
                else:
                    pos[g], dims = (x, 0.0, PARK_Z), (PARK_SIZE, PARK_SIZE)
                if shape == "box":
                    half = (dims[0], OBSTACLE_HALF_DEPTH if filled else PARK_SIZE, dims[1])
                    size[g], rbound[g] = half, float(np.linalg.norm(half))
                elif shape == "sphere":
                    half = (dims[0],) * 3
                    size[g], rbound[g] = (dims[0], 0.0, 0.0), dims[0]
                else:  # a capsule: radius, half-length along its own z (the geom is turned to lie along x)
                    r, h = dims[0], dims[1]
                    half = (r, r, h + r)
                    size[g], rbound[g] = (r, h, 0.0), h + r
                aabb[g] = (0.0, 0.0, 0.0, *half)
        return {"geom_pos": pos, "geom_size": size, "geom_rbound": rbound, "geom_aabb": aabb}
