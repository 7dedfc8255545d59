"""The reference runs that pin the planner's behaviour on the cpu backend, move for move and bit for
bit (wall-clock fields aside): episodes on every terrain kind with every search, favourite motions,
warm starts, calibration, mismatched physics, the trials mini-grid and the repeatability study at a
small size. tests/test_reference.py replays them and compares.

    python tests/reference/record.py        # rewrites tests/reference/*.json from today's code

Rewrite them only for a deliberate change of behaviour, and say so in the commit.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile

from mjx_imagine.config import IMAGINED, REAL

HERE = pathlib.Path(__file__).resolve().parent
# Fields that measure the machine, not the robot: dropped before comparing.
MACHINE_FIELDS = {"wall_seconds", "planning_wall_seconds", "device", "session", "ended_at",
                  "load_average", "command", "moves_file", "timing", "xla_flags", "version",
                  "mission_wall_seconds"}

# (name, terrain, PlanConfig keyword arguments); the cap keeps each run short.
EPISODES = [(f"{kind}-{algo}-s{seed}", kind, dict(algo=algo, seed=seed))
            for kind in ("flat", "rectangles", "spheres", "staircase", "alternator")
            for algo in ("random", "de", "pso") for seed in (0, 1)] + [
    ("spheres-pso-memory-warm", "spheres", dict(algo="pso", memory=3, warm_start=True)),
    ("rectangles-de-reverse", "rectangles", dict(algo="de", reverse_and_repeat=True)),
    ("flat-random-calibrate", "flat", dict(calibrate=True, imagined=dict(gravity=6.0))),
    ("flat-pso-viscous", "flat", dict(algo="pso", both=dict(viscosity=0.5))),
]
SIZE = dict(generations=3, population=8, max_seconds=12.0, backend="cpu")


def strip(obj):
    """obj without MACHINE_FIELDS, at any depth."""
    if isinstance(obj, dict):
        return {k: strip(v) for k, v in obj.items() if k not in MACHINE_FIELDS}
    if isinstance(obj, list):
        return [strip(v) for v in obj]
    return obj


def episode(kind: str, kwargs: dict) -> dict:
    """One episode's run record (wall-clock fields stripped)."""
    import dataclasses

    from mjx_imagine import terrain
    from mjx_imagine.config import PlanConfig
    from mjx_imagine.planning.episode import run_episode

    kwargs = dict(kwargs)
    imagined = kwargs.pop("imagined", {})
    both = kwargs.pop("both", {})
    config = PlanConfig(
        real_physics=dataclasses.replace(REAL, **both),
        imagined_physics=dataclasses.replace(IMAGINED, **both, **imagined),
        **SIZE, **kwargs)
    return strip(run_episode(terrain.resolve(kind), config))


def command(*args: str) -> pathlib.Path:
    """Runs `python -m mjx_imagine ARGS --out TMP` and returns TMP."""
    out = pathlib.Path(tempfile.mkdtemp())
    subprocess.run([sys.executable, "-m", "mjx_imagine." + args[0], *args[1:], "--out", str(out)],
                   check=True, capture_output=True)
    return out


def trials() -> list[dict]:
    out = command("trials", "--configs", "2x4", "--terrains", "flat,spheres", "--trials", "1",
                  "--max-seconds", "8", "--backend", "cpu", "--no-report")
    return [strip(json.loads(line)) for line in (out / "trials.jsonl").read_text().splitlines()]


def consistency() -> dict:
    out = command("consistency", "--trials", "3", "--repeats", "3", "--backends", "cpu",
                  "--sweep-moves", "4")
    summary = json.loads((out / "summary.json").read_text())
    summary["config"].pop("command", None)
    return strip(summary)


def every() -> dict:
    """Every reference record, by name."""
    out = {name: episode(kind, kwargs) for name, kind, kwargs in EPISODES}
    out["trials"] = trials()
    out["consistency"] = consistency()
    return out


def canonical(obj):
    """obj as JSON gives it back (tuples become lists; floats round-trip exactly)."""
    return json.loads(json.dumps(obj))


if __name__ == "__main__":
    for name, record in every().items():
        (HERE / f"{name}.json").write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        print(name)
