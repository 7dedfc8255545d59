"""Planning by imagination: the searches (search.py), one planning cycle (cycle.py), one real move
(real.py), the episode loop (episode.py), planning while moving (realtime.py), batched episodes
(batched.py), favourite motions (memory.py) and online calibration (calibrate.py)."""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["batched", "calibrate", "cycle", "episode", "memory", "real", "realtime", "search", "watch"]
