"""The study's choices by name, as the command line offers them: plain data, so that its --help and
bad flags are answered before JAX and MuJoCo load (cli/consistency.py)."""

BACKENDS = ("cpu", "mjx")
MODES = ("full", "partial", "perturbed")  # the reset modes (the package's docstring)
SOLVER_NAMES = ("newton", "cg", "pgs")  # the cpu backend's constraint solvers (runs.SOLVERS)
PHYSICS_NAMES = ("real", "imagined")  # whose settings the study runs (study.PHYSICS)
