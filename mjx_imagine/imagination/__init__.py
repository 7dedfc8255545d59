"""The batched imagination: the one rollout kernel (kernel.py), the cpu backend (cpu.py), the obstacle
window (window.py), physics knobs written into models (knobs.py) and the Imagination (imagine.py)."""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["cpu", "fused", "imagine", "kernel", "knobs", "window"]
