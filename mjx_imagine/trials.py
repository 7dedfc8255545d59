"""python -m mjx_imagine.trials: the paper's grid of trials and its report (mjx_imagine/cli/trials.py;
the grid, its store, runner, statistics and report are in mjx_imagine/studies/trials/)."""

import sys

from mjx_imagine.cli.trials import main

if __name__ == "__main__":
    sys.exit(main())
