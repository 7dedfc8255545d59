"""Planning by imagination: the searches (search.py), one planning cycle (cycle.py), one real move
(real.py), the episode loop (episode.py), planning while moving (realtime.py), batched episodes
(batched.py), favourite motions (memory.py) and online calibration (calibrate.py)."""
