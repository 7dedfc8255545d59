"""The paper's studies: the trials grid (trials.py), repeatability (consistency.py) and adaptation
(adapt.py)."""
