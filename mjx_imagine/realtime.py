"""python -m mjx_imagine.realtime: planning while moving against stopping to think (mjx_imagine/cli/realtime.py).

Ctrl-C is handled from the first line on, before JAX and MuJoCo load: one line, exit status 130
(cli/interrupt.py).
"""

import signal
import sys

from mjx_imagine.cli import interrupt

PROG = "python -m mjx_imagine.realtime"


def main(argv=None) -> int:
    with interrupt.handled(PROG):
        from mjx_imagine.cli.realtime import main as realtime

        return realtime(argv)


if __name__ == "__main__":
    status = main()
    for s in interrupt.SIGNALS:  # a Ctrl-C while Python shuts down changes nothing
        signal.signal(s, signal.SIG_IGN)
    sys.exit(status)
