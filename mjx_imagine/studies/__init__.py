"""The paper's studies: the trials grid (trials/), repeatability (consistency/), adaptation
(adapt.py) and planning while moving (realtime.py)."""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["adapt", "consistency", "realtime", "trials"]
