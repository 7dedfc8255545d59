"""Shared command-line plumbing: bad input exits 2 with one line on stderr, never a traceback."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import sys


class BadInput(ValueError):
    """Input the user can fix; the message is shown as is."""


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
    """Turns the project's input errors into exit status 2 and one line."""
    from mjx_imagine.terrain import TerrainError

    try:
        yield
    except (BadInput, TerrainError) as e:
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


def check_out_dir(path) -> pathlib.Path:
    """An output directory that may not exist yet; refuses a path that is a file."""
    out = pathlib.Path(path)
    if out.exists() and not out.is_dir():
        raise BadInput(f"output directory {str(out)!r} is a file")
    return out


def read_json(path, what: str, error=BadInput):
    """Parses a JSON file; raises `error` with one line naming the file and the problem."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise error(f"{what} file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"cannot read {what} file {str(path)!r}: {e}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{what} file {str(path)!r} is not valid JSON: {e}") from None


def write_json(path, obj) -> None:
    """Atomic: a reader never sees a half-written file, and a crash keeps the old one."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(tmp, path)
