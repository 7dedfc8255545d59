"""python -m mjx_imagine.realtime: planning while moving against stopping to think (mjx_imagine/cli/realtime.py)."""

import sys

from mjx_imagine.cli.realtime import main

if __name__ == "__main__":
    sys.exit(main())
