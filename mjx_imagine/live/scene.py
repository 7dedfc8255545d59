"""What the live page draws, as plain JSON-ready data: the course, the robot's geoms at a pose, and
the ghosts of one planning cycle (the winner, the best few, a sample of the rest).

The page draws in the x-z plane in metres and knows nothing of the robot: each pose is a list of
its geoms as they stand in the world, so another robot draws without touching the page.
    ["box", x, z, angle, half_x, half_z]     angle: radians, counter-clockwise from +x (z up)
    ["capsule", x1, z1, x2, z2, radius]      the segment's ends
    ["sphere", x, z, radius]
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_imagine import constants
from mjx_imagine.terrain import Terrain

DIGITS = 4  # 0.1 mm: plenty for a page, and a third of the characters of a float's repr
ROBOT_EVERY = 2  # the real robot at every 2nd 50 Hz frame: 25 poses a move
PATH_EVERY = 5  # a ghost's chassis path at every 5th frame: 10 Hz, 11 points with its start
BEST = 4  # ghosts drawn faintly besides the winner: the best few of the cycle ...
REST = 8  # ... and a sample of the others

_G = mujoco.mjtGeom


def course(terrain: Terrain) -> dict:
    """The course as the page draws it (terrain.to_dict's fields, rounded)."""
    d = terrain.to_dict()
    return {"name": terrain.name or terrain.kind, "kind": terrain.kind, "length": terrain.length,
            "obstacles": [{"shape": o["shape"], "x": round(o["x"], DIGITS), "z": round(o["z"], DIGITS),
                           "size": [round(s, DIGITS) for s in o["size"]]} for o in d["obstacles"]]}


class Poser:
    """Robot poses as the page's geom lists, from qpos, by C MuJoCo's kinematics on `model` (the
    real world's: the imagination's robot is the same, and so is its qpos)."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)
        drawn = (int(_G.mjGEOM_BOX), int(_G.mjGEOM_CAPSULE), int(_G.mjGEOM_SPHERE))
        # The robot's geoms: those on a body other than the world's (the terrain is static)
        self.geoms = [g for g in range(model.ngeom)
                      if model.geom_bodyid[g] != 0 and int(model.geom_type[g]) in drawn]
        # qpos[:2] + offset: the chassis in the world; the chassis is the root body, body 1 (robot.py)
        self.offset = model.body_pos[1, [0, 2]].copy()

    def pose(self, qpos) -> list:
        """The robot's geoms at `qpos` (nq,)."""
        return self.poses(np.asarray(qpos)[None])[0]

    def poses(self, qpos) -> list:
        """The robot's geoms at each row of `qpos` (n, nq): the kinematics a row at a time, the
        shapes for all rows at once (the planner's thread waits for this)."""
        m, d = self.model, self.data
        qpos = np.asarray(qpos, np.float64)
        xpos = np.empty((len(qpos), len(self.geoms), 3))
        xmat = np.empty((len(qpos), len(self.geoms), 9))
        for i, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            xpos[i], xmat[i] = d.geom_xpos[self.geoms], d.geom_xmat[self.geoms]
        columns = []  # per geom: (name, (n, k) values)
        for j, g in enumerate(self.geoms):
            x, z, mat, size = xpos[:, j, 0], xpos[:, j, 2], xmat[:, j], m.geom_size[g]
            kind = int(m.geom_type[g])
            if kind == _G.mjGEOM_BOX:
                one = np.ones_like(x)
                values = [x, z, np.arctan2(mat[:, 6], mat[:, 0]), size[0] * one, size[2] * one]
                name = "box"
            elif kind == _G.mjGEOM_CAPSULE:  # its axis is the geom's local z
                ax, az = mat[:, 2] * size[1], mat[:, 8] * size[1]
                values, name = [x - ax, z - az, x + ax, z + az, size[0] * np.ones_like(x)], "capsule"
            else:
                values, name = [x, z, size[0] * np.ones_like(x)], "sphere"
            columns.append((name, np.round(np.stack(values, axis=1), DIGITS).tolist()))
        return [[[name, *rows[i]] for name, rows in columns] for i in range(len(qpos))]

    def path(self, frames) -> list:
        """A chassis path [[x, z], ...] from (n, nq) qpos."""
        xz = np.round(np.asarray(frames)[:, :2] + self.offset, DIGITS)
        return xz.tolist()


def summary(fitness) -> tuple[float | None, float | None]:
    """(best, median) of one generation's fitness, leaving out the flagged robots' -1e6 (and
    anything non-finite): none when every robot was flagged."""
    f = np.asarray(fitness, np.float64)
    f = f[np.isfinite(f) & (f > constants.FLAGGED_DX)]
    if f.size == 0:
        return None, None
    return round(float(f.max()), DIGITS), round(float(np.median(f)), DIGITS)


class Ghosts:
    """One planning cycle's imagined robots, kept generation by generation (imagined): every
    candidate's rates and fitness, and its chassis path and end qpos at PATH_EVERY frames."""

    def __init__(self):
        self.rates, self.fitness, self.frames = [], [], []
        self.generations: list[tuple] = []  # (best, median) of each generation

    def add(self, rates, fitness, frames) -> None:
        """rates (p, 4), fitness (p,), frames (p, 50, nq) of one generation."""
        self.rates.append(np.asarray(rates, np.float64))
        self.fitness.append(np.asarray(fitness, np.float64))
        self.frames.append(np.asarray(frames[:, PATH_EVERY - 1::PATH_EVERY], np.float64))
        self.generations.append(summary(fitness))

    def pick(self, winner_rates, seed: int) -> list[tuple[str, int, int, float]]:
        """(role, generation, row, imagined dx) of the ghosts drawn: the winner (the candidate whose rates are
        the cycle's I_F), the BEST fittest others, and REST others sampled (seeded by `seed`, the
        move's index: the run's own keys are untouched). Flagged robots are never drawn."""
        if not self.rates:
            return []
        rates, fitness = np.concatenate(self.rates), np.concatenate(self.fitness)
        sizes = np.cumsum([0] + [len(r) for r in self.rates])
        ok = np.flatnonzero(np.isfinite(fitness) & (fitness > constants.FLAGGED_DX))
        if ok.size == 0:
            return []
        gap = np.abs(rates[ok] - np.asarray(winner_rates, np.float64)).max(axis=1)
        winner = ok[np.argmin(gap)] if gap.min() < 1e-3 else ok[np.argmax(fitness[ok])]
        others = ok[ok != winner]
        # one ghost a rate vector: elitist searches imagine their best again every generation
        _, first = np.unique(np.round(rates[others], 5), axis=0, return_index=True)
        others = others[np.sort(first)]
        best = others[np.argsort(-fitness[others], kind="stable")[:BEST]]
        rest = np.setdiff1d(others, best)
        if rest.size > REST:
            rest = np.sort(np.random.default_rng(seed).choice(rest, REST, replace=False))
        picked = [("winner", winner)] + [("best", i) for i in best] + [("rest", i) for i in rest]
        out = []
        for role, i in picked:
            gen = int(np.searchsorted(sizes, i, side="right") - 1)
            out.append((role, gen, int(i - sizes[gen]), float(fitness[i])))
        return out

    def draw(self, poser: Poser, start_qpos, winner_rates, seed: int) -> list[dict]:
        """The picked ghosts as the page draws them: role, imagined dx, chassis path from
        `start_qpos` (the cycle's start), end pose."""
        out = []
        for role, gen, row, dx in self.pick(winner_rates, seed):
            frames = self.frames[gen][row]
            out.append({"role": role, "dx": round(dx, DIGITS),
                        "path": poser.path(np.vstack([np.asarray(start_qpos)[None], frames])),
                        "end": frames[-1]})
        for ghost, end in zip(out, poser.poses([g["end"] for g in out]) if out else []):
            ghost["end"] = end
        return out
