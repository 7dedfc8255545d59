"""python -m mjx_imagine.view RUN_DIR: a finished run in the live page (mjx_imagine/cli/view.py)."""

import sys

from mjx_imagine.cli.view import main

if __name__ == "__main__":
    sys.exit(main())
