"""The fused imagination's physics: a planar MjModel read and checked (model.py), C MuJoCo's contact
functions for geoms turned about y (geometry.py), and the Warp kernel that runs a whole imagined second
of each robot in one thread (kernel.py). Imports Warp: only the fused backend loads it."""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["kernel", "model"]
