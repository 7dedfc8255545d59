"""python -m mjx_imagine.consistency: the paper's repeatability study (Sect. IV) (mjx_imagine/studies/consistency.py)."""

import sys

from mjx_imagine.studies.consistency import main

if __name__ == "__main__":
    sys.exit(main())
