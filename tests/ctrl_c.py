"""What the study commands' tests share: a command stopped by a real Ctrl-C part-way, as a
terminal delivers it."""

import pathlib
import signal
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent


def interrupted(module: str, *args, after: str) -> tuple[int, list[str], float]:
    """Starts `python -m mjx_imagine.MODULE ARGS`, sends SIGINT once a line holding `after` is on
    stderr; returns (exit status, stderr's lines, seconds from the signal to the exit)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # not ignored in the child
    try:
        proc = subprocess.Popen([sys.executable, "-m", f"mjx_imagine.{module}", *map(str, args)],
                                cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    seen = []
    while True:
        line = proc.stderr.readline()
        assert line, "".join(seen)  # the command must not end by itself
        seen.append(line)
        if after in line:
            break
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    status = proc.wait(timeout=60)
    return status, "".join(seen + [rest]).strip().splitlines(), time.perf_counter() - t0
