"""The paper's studies: the trials grid (trials.py), repeatability (consistency/) and adaptation
(adapt.py)."""
