"""python -m mjx_imagine.adapt: mismatched physics and online calibration (mjx_imagine/cli/adapt.py)."""

import sys

from mjx_imagine.cli.adapt import main

if __name__ == "__main__":
    sys.exit(main())
