"""python -m mjx_imagine.consistency: the paper's repeatability study (Sect. IV) (mjx_imagine/cli/consistency.py).

Ctrl-C is handled from the first line on, before JAX and MuJoCo load: one line, exit status 130
(cli/interrupt.py).
"""

from mjx_imagine.cli import interrupt

PROG = "python -m mjx_imagine.consistency"


def main(argv=None) -> int:
    return interrupt.entry(PROG, "mjx_imagine.cli.consistency", argv)


if __name__ == "__main__":
    interrupt.exit_with(main())
