"""python -m mjx_imagine.trials: the paper's grid of trials and its report (mjx_imagine/studies/trials.py)."""

import sys

from mjx_imagine.studies.trials import main

if __name__ == "__main__":
    sys.exit(main())
