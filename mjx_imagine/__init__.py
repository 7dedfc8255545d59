"""mjx_imagine: a robot that plans by imagining itself in a physics world model (MuJoCo / MJX).

    import mjx_imagine as mi

    terrain = mi.resolve_terrain("spheres")
    imagination = mi.Imagination(terrain, backend="cpu")      # or "mjx", "warp"
    state = mi.capture(mi.start(imagination.model))
    fitness = imagination.imagine(state, rates).fitness        # rates: (p, 4) -> (p,)
    record = mi.run_episode(terrain, mi.PlanConfig(algo="pso", generations=30, population=5))
    record = mi.run_episode(terrain, mi.PlanConfig(robot="crawler", task="reach:5"))   # docs/robots.md

The public names below load their module on first use, so importing the package starts neither
JAX nor MuJoCo. Layers, each importing only those below it: cli -> studies (live beside it) ->
planning -> imagination (render beside it) -> physics -> world, robot, task, terrain, config ->
errors, io, constants, resources.
"""

import importlib

__version__ = "0.1.0"

# public name -> (module, attribute)
_API = {
    # errors and settings
    "InputError": ("mjx_imagine.errors", "InputError"),
    "TerrainError": ("mjx_imagine.errors", "TerrainError"),
    "MemoryFileError": ("mjx_imagine.errors", "MemoryFileError"),
    "RobotError": ("mjx_imagine.errors", "RobotError"),
    "TaskError": ("mjx_imagine.errors", "TaskError"),
    "Physics": ("mjx_imagine.config", "Physics"),
    "REAL": ("mjx_imagine.config", "REAL"),
    "IMAGINED": ("mjx_imagine.config", "IMAGINED"),
    "PlanConfig": ("mjx_imagine.config", "PlanConfig"),
    "BACKENDS": ("mjx_imagine.config", "BACKENDS"),
    # terrains and worlds
    "Terrain": ("mjx_imagine.terrain", "Terrain"),
    "Obstacle": ("mjx_imagine.terrain", "Obstacle"),
    "generate_terrain": ("mjx_imagine.terrain", "generate"),
    "resolve_terrain": ("mjx_imagine.terrain", "resolve"),
    "load_terrain": ("mjx_imagine.terrain", "load"),
    "save_terrain": ("mjx_imagine.terrain", "save"),
    "State": ("mjx_imagine.world", "State"),
    "capture": ("mjx_imagine.world", "capture"),
    "restore": ("mjx_imagine.world", "restore"),
    "start": ("mjx_imagine.world", "start"),
    "real_world": ("mjx_imagine.world", "real_world"),
    "imagination_model": ("mjx_imagine.world", "imagination_model"),
    # robots and tasks
    "Robot": ("mjx_imagine.robot", "Robot"),
    "resolve_robot": ("mjx_imagine.robot", "resolve"),
    "Task": ("mjx_imagine.task", "Task"),
    "parse_task": ("mjx_imagine.task", "parse"),
    # the imagination
    "Imagination": ("mjx_imagine.imagination.imagine", "Imagination"),
    "Imagined": ("mjx_imagine.imagination.imagine", "Imagined"),
    "rollout": ("mjx_imagine.imagination.kernel", "rollout"),
    "Rollout": ("mjx_imagine.imagination.kernel", "Rollout"),
    "imagine_population": ("mjx_imagine.imagination.kernel", "imagine_population"),
    # planning
    "SEARCHES": ("mjx_imagine.planning.search", "SEARCHES"),
    "make_search": ("mjx_imagine.planning.search", "make"),
    "random_search": ("mjx_imagine.planning.search", "random_search"),
    "differential_evolution": ("mjx_imagine.planning.search", "differential_evolution"),
    "particle_swarm": ("mjx_imagine.planning.search", "particle_swarm"),
    "Cycle": ("mjx_imagine.planning.cycle", "Cycle"),
    "plan_cycle": ("mjx_imagine.planning.cycle", "plan_cycle"),
    "execute": ("mjx_imagine.planning.real", "execute"),
    "Episode": ("mjx_imagine.planning.episode", "Episode"),
    "run_episode": ("mjx_imagine.planning.episode", "run_episode"),
    "run_batched": ("mjx_imagine.planning.batched", "run_batched"),
    "run_pipelined": ("mjx_imagine.planning.realtime", "run_pipelined"),
    "WallClock": ("mjx_imagine.planning.realtime", "WallClock"),
    "FixedLatency": ("mjx_imagine.planning.realtime", "FixedLatency"),
    "Memory": ("mjx_imagine.planning.memory", "Memory"),
    "Calibrator": ("mjx_imagine.planning.calibrate", "Calibrator"),
    "Watch": ("mjx_imagine.planning.watch", "Watch"),
    # the live view (the live extra)
    "Live": ("mjx_imagine.live.watcher", "Live"),
}

__all__ = sorted(_API)


def __getattr__(name):
    if name not in _API:
        raise AttributeError(f"module 'mjx_imagine' has no attribute {name!r}")
    module, attribute = _API[name]
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__():
    return __all__ + ["__version__"]
