"""python -m mjx_imagine.consistency: the paper's repeatability study (Sect. IV) (mjx_imagine/cli/consistency.py)."""

import sys

from mjx_imagine.cli.consistency import main

if __name__ == "__main__":
    sys.exit(main())
