"""python -m mjx_imagine.adapt: mismatched physics and online calibration (mjx_imagine/studies/adapt.py)."""

import sys

from mjx_imagine.studies.adapt import main

if __name__ == "__main__":
    sys.exit(main())
