"""mjx_imagine: a robot that plans by imagining itself in a physics world model (MuJoCo / MJX).

Modules: terrain (courses), world (the two worlds), imagine (batched imagination), search (random,
DE, PSO), planner (the real-world loop), plan (the command). Importing this package has no side
effects; submodules are imported on demand.
"""

__version__ = "0.1.0"
