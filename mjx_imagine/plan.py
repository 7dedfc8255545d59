"""python -m mjx_imagine.plan: plan by imagination and move the robot to the finish line (mjx_imagine/cli/plan.py)."""

import sys

from mjx_imagine.cli.plan import main

if __name__ == "__main__":
    sys.exit(main())
