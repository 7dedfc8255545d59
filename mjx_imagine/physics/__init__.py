"""The imagination's step: MJX with capped pairs (pairs.py), planar contacts (planar.py), written-out
linear algebra (linalg.py), and the guards of every step in both worlds (guards.py). The only
importer of MJX internals."""
