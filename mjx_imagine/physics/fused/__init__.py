"""The fused imagination's physics: a planar MjModel read and checked (model.py), C MuJoCo's contact
functions for geoms turned about y (geometry.py), and the Warp kernel that runs a whole imagined second
of each robot in one thread (kernel.py). Imports Warp: only the fused backend loads it."""
