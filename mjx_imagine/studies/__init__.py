"""The paper's studies: the trials grid (trials/), repeatability (consistency/), adaptation
(adapt.py) and planning while moving (realtime.py)."""
