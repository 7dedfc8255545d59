"""The batched imagination: the one rollout kernel (kernel.py), the cpu backend (cpu.py), the obstacle
window (window.py), physics knobs written into models (knobs.py) and the Imagination (imagine.py)."""
