"""Shared command-line plumbing: bad input exits 2 with one line on stderr, never a traceback."""

from __future__ import annotations

import argparse
import contextlib
import sys

from mjx_imagine.errors import InputError

_PROG = ["mjx_imagine"]  # the running command's name, for error lines


def fail(message: str):
    print(f"{_PROG[0]}: error: {message}", file=sys.stderr)
    sys.exit(2)


class Parser(argparse.ArgumentParser):
    """argparse, but its usage errors are one line too."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _PROG[0] = " ".join(self.prog.split()[:3])  # subcommand parsers keep the command's name

    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)


@contextlib.contextmanager
def bad_input():
    """Turns the library's input errors into exit status 2 and one line."""
    try:
        yield
    except InputError as e:
        fail(str(e))


def _number(kind, check, what):
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {kind.__name__}") from None
        if not check(v) or v != v:
            raise argparse.ArgumentTypeError(f"{text!r} must be {what}")
        return v

    return parse


positive_int = _number(int, lambda v: v >= 1, "an integer >= 1")


positive_float = _number(float, lambda v: 0 < v < float("inf"), "a positive number")


nonnegative_float = _number(float, lambda v: 0 <= v < float("inf"), "a number >= 0")
