"""The grid of trials: the paper's constants, one run (Run), the sweep's definition (Sweep), and the
trials' terrain files, each generated once and loaded by every run of its trial.

A course file among the terrains (--terrains flat,my-course.json) is copied once into the sweep's
terrains/ under its label (the file's stem) and is the same course for every trial: only the
planner's seed changes from trial to trial."""

from __future__ import annotations

import dataclasses
import hashlib
import pathlib

from mjx_imagine.config import describe
from mjx_imagine.errors import InputError
from mjx_imagine.resources import MOVE_OVERHEAD

FORMAT = "mjx_imagine.trials/1"
PAPER_CONFIGS = ((4, 5), (30, 5), (2, 30), (30, 30))
PAPER_TERRAINS = ("flat", "rectangles", "spheres", "alternator")
PAPER_ALGOS = ("random", "de", "pso")
PAPER_TRIALS = 10

# Table I of the paper: mean real seconds to the finish over 10 trials, keyed (g x p, terrain, search).
# The extracted table prints its first block as "5 4"; Sect. V-A names it g = 4, p = 5.
PAPER_TABLE = {
    ("4x5", "flat", "random"): 18.43, ("4x5", "flat", "de"): 31.38, ("4x5", "flat", "pso"): 24.8,
    ("4x5", "rectangles", "random"): 143.12,
    ("30x5", "flat", "random"): 13.6, ("30x5", "flat", "de"): 16.77, ("30x5", "flat", "pso"): 17.29,
    ("30x5", "rectangles", "random"): 46.34, ("30x5", "rectangles", "de"): 51.01,
    ("30x5", "rectangles", "pso"): 62.79,
    ("30x5", "spheres", "random"): 28.99, ("30x5", "spheres", "de"): 28.56,
    ("30x5", "spheres", "pso"): 27.42,
    ("2x30", "flat", "random"): 22.17, ("2x30", "flat", "de"): 24.33, ("2x30", "flat", "pso"): 28.4,
    ("2x30", "rectangles", "random"): 115.0, ("2x30", "rectangles", "de"): 90.43,
    ("2x30", "rectangles", "pso"): 144.13,
    ("2x30", "spheres", "random"): 43.0, ("2x30", "spheres", "de"): 38.17,
    ("2x30", "spheres", "pso"): 45.73,
    ("2x30", "alternator", "random"): 210.2, ("2x30", "alternator", "de"): 248.23,
    ("2x30", "alternator", "pso"): 214.9,
    ("30x30", "flat", "random"): 18.08, ("30x30", "flat", "de"): 17.05,
    ("30x30", "flat", "pso"): 17.51,
    ("30x30", "rectangles", "random"): 67.36, ("30x30", "rectangles", "de"): 82.56,
    ("30x30", "rectangles", "pso"): 101.47,
    ("30x30", "spheres", "random"): 36.0, ("30x30", "spheres", "de"): 41.85,
    ("30x30", "spheres", "pso"): 46.95,
    ("30x30", "alternator", "random"): 132.55, ("30x30", "alternator", "de"): 146.5,
    ("30x30", "alternator", "pso"): 130.71,
}
PAPER_P = {"de": 0.378, "pso": 0.241}  # one-sided Mann-Whitney U, random vs each CI search
PAPER_SKEW = {"random": 2.13, "de": 2.16, "pso": 3.77}
ALPHA = 0.05

# A run's cost in the ETA: imagined robot-seconds per move (g x p) plus the real world's and the
# search's fixed share per move, measured on a 2-core CPU as worth about 25 imagined robot-seconds.
FIXED_COST = MOVE_OVERHEAD


@dataclasses.dataclass(frozen=True)
class Run:
    """One run of the grid."""

    generations: int
    population: int
    terrain: str
    trial: int
    algo: str

    @property
    def config(self) -> str:
        return f"{self.generations}x{self.population}"

    @property
    def key(self) -> str:
        return f"{self.config}/{self.terrain}/{self.trial}/{self.algo}"

    @property
    def stem(self) -> str:
        return f"{self.config}-{self.terrain}-t{self.trial}-{self.algo}"

    @property
    def cost(self) -> int:
        return self.generations * self.population + FIXED_COST


def parse_configs(text: str) -> tuple[tuple[int, int], ...]:
    """'30x5,2x30' -> ((30, 5), (2, 30)): g x p pairs, each >= 1, no repeats; raises InputError."""
    out = []
    for item in text.split(","):
        g, sep, p = item.strip().lower().partition("x")
        if not sep or not g.isdigit() or not p.isdigit() or int(g) < 1 or int(p) < 1:
            raise InputError(
                f"{item.strip()!r} is not a config GxP with integers G, P >= 1 (e.g. 30x5)")
        out.append((int(g), int(p)))
    if len(set(out)) != len(out):
        raise InputError(f"{text!r} repeats a config")
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """Everything the grid is, as validated flags."""

    configs: tuple[tuple[int, int], ...]
    terrains: tuple[str, ...]
    algos: tuple[str, ...]
    trials: int
    seed: int
    length: float | None
    backend: str
    max_seconds: float
    memory: int
    warm_start: bool
    real_physics: object
    imagined_physics: object
    robot: str = "tumblebot"  # a shipped robot's name or a robot file
    task: str = "forward"  # task.py's spec
    courses: tuple[tuple[str, str], ...] = ()  # (label among terrains, course file) of each file given

    @property
    def course_files(self) -> dict[str, str]:
        return dict(self.courses)

    def check(self) -> Sweep:
        """Raises InputError naming the first setting no run could use; returns the sweep."""
        from mjx_imagine import robot as robots
        from mjx_imagine import task as tasks
        from mjx_imagine import terrain

        files = self.course_files
        robot = robots.resolve(self.robot)
        task = tasks.parse(self.task)
        if self.memory and robot.name != robots.DEFAULT:
            raise InputError("--memory is the tumblebot's: give it without --robot")
        for kind in self.terrains:
            if kind in files:
                tasks.check_course(task, terrain.load(files[kind]).length)
                continue
            if self.length is not None:
                terrain.check_length(kind, self.length, what="--length: ")
            tasks.check_course(task, 8.0 if self.length is None else self.length)
        for g, p in self.configs:
            for algo in self.algos:
                try:
                    self.plan_config(Run(g, p, self.terrains[0], 0, algo))
                except ValueError as e:
                    raise InputError(f"config {g}x{p} with {algo}: {e}") from None
        return self

    def definition(self) -> dict:
        """What sweep.json stores: the grid and everything that changes a run's outcome. The robot,
        task and course files only where given, so that earlier sweeps resume as they were."""
        from mjx_imagine import robot as robots
        from mjx_imagine import terrain

        extra = {}
        robot = robots.resolve(self.robot)
        if robot.describe() != robots.DEFAULT:
            extra["robot"] = robot.describe()
        if self.task != "forward":
            extra["task"] = self.task
        if self.courses:  # each by its content: a changed file is another sweep
            extra["courses"] = {label: hashlib.sha256(terrain.dumps(terrain.load(path)).encode()).hexdigest()
                                for label, path in self.courses}
        return extra | {
            "format": FORMAT,
            "configs": [f"{g}x{p}" for g, p in self.configs],
            "terrains": list(self.terrains),
            "algos": list(self.algos),
            "trials": self.trials,
            "seed": self.seed,
            "length": self.length,
            "backend": self.backend,
            "max_seconds": self.max_seconds,
            "memory": self.memory,
            "warm_start": self.warm_start,
            "physics": {"real": describe(self.real_physics),
                        "imagined": describe(self.imagined_physics)},
        }

    def runs(self) -> list[Run]:
        """Trial-major, so a sweep stopped part-way has whole trials across the grid."""
        return [Run(g, p, kind, trial, algo) for trial in range(self.trials)
                for g, p in self.configs for kind in self.terrains for algo in self.algos]

    def terrain_seed(self, trial: int) -> int:
        return self.seed + trial

    def plan_config(self, run: Run):
        from mjx_imagine.config import PlanConfig

        return PlanConfig(
            algo=run.algo, generations=run.generations, population=run.population,
            seed=self.terrain_seed(run.trial), backend=self.backend, max_seconds=self.max_seconds,
            real_physics=self.real_physics, imagined_physics=self.imagined_physics,
            memory=self.memory, warm_start=self.warm_start, robot=self.robot, task=self.task)

    def course_path(self, out: pathlib.Path, label: str, trial: int) -> pathlib.Path:
        """The terrain file a run of `trial` on `label` loads: the trial's own generated course of
        a kind, or the one copy of a course file."""
        if label in self.course_files:
            return out / "terrains" / f"{label}.json"
        return terrain_path(out, label, self.terrain_seed(trial))


def terrain_path(out: pathlib.Path, kind: str, seed: int) -> pathlib.Path:
    return out / "terrains" / f"{kind}-{seed}.json"


def course_labels(names) -> tuple[tuple[str, ...], tuple[tuple[str, str], ...]]:
    """--terrains' items (kind names and course files) -> (labels, (label, file) of each file). A
    file's label is its stem, cleaned to letters, digits and ._+-, with "-file" added after a kind's
    name and a number after a label already taken. Raises InputError for an unknown name or a file
    that does not load."""
    import re

    from mjx_imagine import terrain

    labels, courses = [], []
    for name in names:
        if name in terrain.KINDS:
            labels.append(name)
            continue
        if not (name.endswith(".json") or "/" in name or pathlib.Path(name).is_file()):
            raise InputError(f"unknown terrain {name!r} (a kind, {', '.join(terrain.KINDS)}, or a course file)")
        terrain.load(name)  # one line naming the file and its first problem
        label = re.sub(r"[^A-Za-z0-9._+-]", "_", pathlib.Path(name).stem).strip("._") or "course"
        if label in terrain.KINDS:
            label += "-file"
        base, n = label, 2
        while label in labels or label in names:
            label, n = f"{base}-{n}", n + 1
        labels.append(label)
        courses.append((label, str(pathlib.Path(name).resolve())))
    return tuple(labels), tuple(courses)


def check_terrains(out: pathlib.Path, sweep: Sweep) -> None:
    """Existing terrain files must load (a resumed trial keeps the terrain its runs saw)."""
    from mjx_imagine import terrain

    files = sweep.course_files
    for label, source in files.items():
        path = sweep.course_path(out, label, 0)
        if path.exists() and terrain.load(path) != terrain.load(source):
            raise InputError(f"{path} holds another course than {source}")
    for trial in range(sweep.trials):
        for kind in sweep.terrains:
            if kind in files:
                continue
            path = terrain_path(out, kind, sweep.terrain_seed(trial))
            if path.exists():
                t = terrain.load(path)
                if t.kind != kind:
                    raise InputError(f"{path} holds a {t.kind} terrain, not {kind}")


def make_terrains(out: pathlib.Path, sweep: Sweep) -> None:
    """Each trial's terrain of each kind, generated once from the trial's seed and saved."""
    from mjx_imagine import terrain

    (out / "terrains").mkdir(parents=True, exist_ok=True)
    params = {} if sweep.length is None else {"length": sweep.length}
    for label, source in sweep.courses:  # one copy, the same course for every trial
        path = sweep.course_path(out, label, 0)
        if not path.exists():
            terrain.save(terrain.load(source), path)
    for trial in range(sweep.trials):
        for kind in sweep.terrains:
            if kind in sweep.course_files:
                continue
            seed = sweep.terrain_seed(trial)
            path = terrain_path(out, kind, seed)
            if not path.exists():
                terrain.save(terrain.generate(kind, seed, **params), path)
