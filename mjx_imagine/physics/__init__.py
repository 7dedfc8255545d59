"""The imagination's step: MJX with capped pairs (pairs.py), planar contacts (planar.py), written-out
linear algebra (linalg.py), the guards of every step in both worlds (guards.py), the fused backend's
kernel (fused/), and MJX itself (mjx_model.py), the package's one door to MJX's internals."""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["fused", "guards", "mjx_model", "pairs"]
