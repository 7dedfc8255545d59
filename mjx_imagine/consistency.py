"""python -m mjx_imagine.consistency: the paper's repeatability study (Sect. IV) (mjx_imagine/cli/consistency.py).

Ctrl-C is handled from the first line on, before JAX and MuJoCo load: one line, exit status 130
(cli/interrupt.py).
"""

import signal
import sys

from mjx_imagine.cli import interrupt

PROG = "python -m mjx_imagine.consistency"


def main(argv=None) -> int:
    with interrupt.handled(PROG):
        from mjx_imagine.cli.consistency import main as consistency

        return consistency(argv)


if __name__ == "__main__":
    status = main()
    for s in interrupt.SIGNALS:  # a Ctrl-C while Python shuts down changes nothing
        signal.signal(s, signal.SIG_IGN)
    sys.exit(status)
