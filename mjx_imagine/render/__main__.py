"""python -m mjx_imagine.render"""

import sys

from mjx_imagine.cli.render import main

sys.exit(main())
