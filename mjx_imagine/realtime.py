"""python -m mjx_imagine.realtime: planning while moving against stopping to think (mjx_imagine/cli/realtime.py).

Ctrl-C is handled from the first line on, before JAX and MuJoCo load: one line, exit status 130
(cli/interrupt.py).
"""

from mjx_imagine.cli import interrupt

PROG = "python -m mjx_imagine.realtime"


def main(argv=None) -> int:
    return interrupt.entry(PROG, "mjx_imagine.cli.realtime", argv)


if __name__ == "__main__":
    interrupt.exit_with(main())
