"""The commands, a module each, and their shared plumbing: bad input exits 2 with one line on stderr,
never a traceback."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

from mjx_imagine.errors import InputError

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["adapt", "consistency", "interrupt", "plan", "realtime", "render", "terrain", "trials",
           "view"]


def description(doc: str) -> str:
    """A module docstring's first paragraph on one line, for --help: its first line alone may stop
    mid-sentence."""
    return " ".join(doc.strip().split("\n\n")[0].split())


def fail(message: str, prog: str = "mjx_imagine"):
    """One line on stderr naming the command, then exit status 2."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    sys.exit(2)


class Parser(argparse.ArgumentParser):
    """argparse, but its usage errors are one line too."""

    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)


@contextlib.contextmanager
def bad_input(prog: str = "mjx_imagine"):
    """Turns the library's input errors into exit status 2 and one line, named after `prog` (the
    command as typed: "python -m mjx_imagine.plan")."""
    try:
        yield
    except InputError as e:
        fail(str(e), prog)


def check_jax_platforms() -> None:
    """Raises InputError when the JAX_PLATFORMS environment variable asks for a platform that JAX
    cannot start here (JAX_PLATFORMS=cuda without a CUDA build of JAX): JAX would fail later, at its
    first array, with a long traceback (for "cuda", an AssertionError without a message). Every
    backend needs it, cpu included: the planner's keys are JAX arrays. Nothing is done, and JAX is
    not loaded, when the variable is unset."""
    asked = os.environ.get("JAX_PLATFORMS", "").strip()
    if not asked:
        return
    import jax

    try:
        jax.devices()
    except Exception as e:  # noqa: BLE001 - RuntimeError or AssertionError, by platform
        said = str(e).split(" (set JAX_PLATFORMS")[0].strip().splitlines()
        why = f" ({said[0][:160]})" if said else ""
        raise InputError(f"JAX_PLATFORMS={asked} asks for a platform JAX cannot start on this "
                         f"machine{why}: unset it to let JAX choose, or install JAX for that "
                         f"platform") from None


def choices(text: str, allowed, what: str) -> list[str]:
    """A comma-separated list of names, each one of `allowed`, in order and without repeats."""
    items = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in items if s not in allowed]
    if bad or not items:
        raise InputError(f"unknown {what} {', '.join(bad) or repr(text)} "
                         f"(choose from {', '.join(allowed)}, comma-separated)")
    return list(dict.fromkeys(items))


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


port = _number(int, lambda v: 0 <= v <= 65535, "a port number in [0, 65535]")


positive_float = _number(float, lambda v: 0 < v < float("inf"), "a positive number")


nonnegative_float = _number(float, lambda v: 0 <= v < float("inf"), "a number >= 0")


# A run moves in whole one-second moves and stops at the first move that ends past its cap: a cap
# below one move would still make a whole move, and report the cap as 1 s.
time_cap = _number(float, lambda v: 1.0 <= v < float("inf"), "a number of real seconds >= 1 (one move)")


# jax.random.key takes a signed 64-bit seed and numpy's generators no negative one: every command
# takes the seeds both accept, so one seed means the same run wherever it is given.
SEEDS = 2**63
seed = _number(int, lambda v: 0 <= v < SEEDS, "an integer in [0, 2**63)")


def check_seeds(first: int, count: int) -> None:
    """Raises InputError unless the seeds first, first + 1, ..., first + count - 1 are all seeds."""
    if first + count > SEEDS:
        raise InputError(f"--seed {first} with {count} trials runs past the largest seed, 2**63 - 1")
