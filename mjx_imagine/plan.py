"""python -m mjx_imagine.plan: plan by imagination and move the robot to the finish line
(mjx_imagine/cli/plan.py).

Ctrl-C is handled from the first line on, before JAX and MuJoCo load: one line, exit status 130
(cli/interrupt.py).
"""

from mjx_imagine.cli import interrupt

PROG = "python -m mjx_imagine.plan"


def main(argv=None) -> int:
    return interrupt.entry(PROG, "mjx_imagine.cli.plan", argv)


if __name__ == "__main__":
    interrupt.exit_with(main())
