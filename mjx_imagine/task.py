"""Tasks: what a move's fitness is. Every backend scores its imagined robots with the same function.

    forward        progress in +x: the chassis's dx (the paper's fitness, the default)
    reach:X        get to x = X (m) and stay: minus the distance left to X after the move; the episode
                   ends when a real move ends within REACH_TOLERANCE of X
    effort[:W]     progress against effort: dx - W * (the sum of the squared rates), W in m per
                   (rad/s)^2, default EFFORT_WEIGHT

A task's `score(start, moved, rates)` is written once with jax.numpy: start (nq,) is the qpos the
imagined robot set off from, moved (nq,) its displacement over the imagined second (the last frame
less the first), rates (nu,) the rates it held. The mjx and warp backends apply it inside their
jitted rollout, the fused backend to its kernel's final qpos, and the cpu backend to the last of
its recorded frames; a flagged robot scores WORST_FITNESS whatever its task (kernel.fitness_of).
JAX is imported only when a score is computed: parsing a task needs neither JAX nor MuJoCo.
"""

from __future__ import annotations

import dataclasses
import math

from mjx_imagine.errors import TaskError

NAMES = ("forward", "reach", "effort")
SPECS = "forward, reach:X or effort[:W]"
REACH_TOLERANCE = 0.1  # m: a real move that ends this close to X ends a reach task's episode
# The effort task's weight: at 4 motors turning at 6 rad/s the penalty is 0.29 m, about half the
# distance a good move makes, so effort matters without ruling out moving.
EFFORT_WEIGHT = 0.002
MAX_EFFORT_WEIGHT = 10.0


@dataclasses.dataclass(frozen=True)
class Task:
    """One task; frozen and hashable (jitted programs take it as a static argument)."""

    name: str = "forward"
    target: float | None = None  # reach: the x (m) to get to, in world coordinates
    weight: float = 0.0  # effort: m of progress one (rad/s)^2 of squared rate costs
    origin: float = 0.0  # the chassis's world x at qpos x = 0 (set by the imagination for its robot)

    @property
    def spec(self) -> str:
        """The task as --task names it, and as run.json and sweep.json record it."""
        if self.name == "reach":
            return f"reach:{self.target:g}"
        if self.name == "effort":
            return f"effort:{self.weight:g}"
        return self.name

    @property
    def default(self) -> bool:
        return self.name == "forward"

    def placed(self, origin: float) -> Task:
        """This task for a robot whose chassis sits at world x = origin when its qpos x is 0."""
        return dataclasses.replace(self, origin=float(origin))

    def score(self, start, moved, rates):
        """() fitness of one imagined robot (jax.numpy; vmap it for a population): start (nq,),
        moved (nq,), rates (nu,)."""
        import jax.numpy as jnp

        if self.name == "reach":
            return -jnp.abs(start[0] + moved[0] + self.origin - self.target)
        if self.name == "effort":
            return moved[0] - self.weight * jnp.sum(jnp.square(rates.astype(moved.dtype)))
        return moved[0]

    def reached(self, x: float) -> bool:
        """Whether a real move that ends with the chassis at world x ends the episode (reach only;
        the other tasks end at the finish line)."""
        return self.name == "reach" and abs(x - self.target) <= REACH_TOLERANCE


FORWARD = Task()


def parse(text) -> Task:
    """A Task from its spec ("forward", "reach:3.5", "effort", "effort:0.01"); TaskError otherwise."""
    if isinstance(text, Task):
        return text
    if not isinstance(text, str) or not text.strip():
        raise TaskError(f"a task is one of {SPECS}, got {text!r:.60}")
    name, sep, arg = text.strip().partition(":")
    if name not in NAMES:
        raise TaskError(f"unknown task {text!r:.60} (choose from {SPECS})")
    if name == "forward":
        if sep:
            raise TaskError("the forward task takes no value (forward, not forward:...)")
        return FORWARD
    if name == "reach" and not sep:
        raise TaskError("the reach task needs its x in metres: reach:X, e.g. reach:3.5")
    value = EFFORT_WEIGHT
    if sep:
        try:
            value = float(arg)
        except ValueError:
            raise TaskError(f"task {text!r:.60}: {arg!r:.40} is not a number") from None
        if not math.isfinite(value):
            raise TaskError(f"task {text!r:.60}: its value must be a finite number")
    if name == "reach":
        if value <= 0:
            raise TaskError(f"task {text!r:.60}: X must lie ahead of the start at x = 0 (X > 0)")
        return Task("reach", target=value)
    if not 0 < value <= MAX_EFFORT_WEIGHT:
        raise TaskError(f"task {text!r:.60}: the effort weight must lie in (0, {MAX_EFFORT_WEIGHT:g}]")
    return Task("effort", weight=value)


def check_course(task: Task, length: float) -> None:
    """Raises TaskError when a reach task's X lies beyond the course's finish line."""
    if task.name == "reach" and task.target > length:
        raise TaskError(f"task {task.spec}: X = {task.target:g} m lies beyond the course's length "
                        f"{length:g} m")
