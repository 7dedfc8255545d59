"""Ctrl-C for a command: one line on stderr and exit status 130, never a traceback, at any moment
(SIGTERM alike, with 143).

    with interrupt.handled(PROG) as stop:     # installs the SIGINT handler (restored after)
        ...                                   # start-up: Ctrl-C exits at once (cleanups run)
        stop.mode = "raise"                   # the work: KeyboardInterrupt, for a clean stop
        record = run_episode(..., stop=stop)  # stop() is true once Ctrl-C was pressed
        stop.mode = "hold"                    # writing: the flag is set, nothing is raised

Python's own handler raises KeyboardInterrupt wherever the main thread is, which loses it inside a
garbage-collection callback (JAX's _xla_gc_callback: "Exception ignored", and the run goes on) and
prints a traceback from the middle of an import. The handler here acts by phase instead (`mode`):
- "exit" (the start, until the work begins): nothing is written yet, so it prints its line, runs
  the cleanups (e.g. removing the folder made for the run) and ends the process (os._exit) at once.
- "raise": KeyboardInterrupt where the main thread is, except where Python would swallow it (in a
  garbage collection: a gc callback, a weakref callback or a finalizer it runs; or a __del__): there
  the signal is sent again 20 ms later.
- "hold": only the flag; whoever holds it looks at `requested` when done.
Standard library only, so that the entry points install it before JAX and MuJoCo load.
"""

from __future__ import annotations

import contextlib
import gc
import importlib
import os
import signal
import sys
import threading

EXIT_STATUS = 130  # 128 + SIGINT, what a shell reports for a command stopped by Ctrl-C
SIGNALS = (signal.SIGINT, signal.SIGTERM)  # SIGTERM (kill, timeout) is met alike, with status 143
MODES = ("exit", "raise", "hold")
RETRY_SECONDS = 0.02
# Whether a garbage collection is under way (its own gc callback, while a handler is installed):
# Python code run inside one, whatever calls it, prints and ignores what it raises.
_collecting = [False]


def _track_collection(phase, info) -> None:
    _collecting[0] = phase == "start"


class Interrupt:
    """The SIGINT handler of one command (see the module docstring); true once Ctrl-C was pressed."""

    def __init__(self, prog: str):
        self.prog = prog
        self.requested = False
        self.status = EXIT_STATUS  # 128 + the signal's number
        self.mode = "exit"
        self.message = "interrupted; nothing written"  # the line "exit" prints
        self.line_open = False  # a progress line without its newline is on stderr (compiling ...)
        self.cleanups: list = []  # run before an "exit" ends the process, last first

    def __call__(self) -> bool:
        """Whether Ctrl-C was pressed (run_episode's stop, asked between moves)."""
        return self.requested

    def handle(self, signum, frame) -> None:
        if not self.requested:
            self.status = 128 + signum
        self.requested = True
        if self.mode == "exit":
            self.exit_now()
        elif self.mode == "raise":
            if _swallowed_at(frame):
                _send_again(signum)
                return
            raise KeyboardInterrupt

    def say(self, line: str) -> None:
        """`line` on stderr, on a line of its own (os.write: safe inside a signal handler, even
        while the interrupted code was printing)."""
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        text = ("\n" if self.line_open else "") + f"{self.prog}: {line}\n"
        self.line_open = False
        with contextlib.suppress(OSError):
            os.write(2, text.encode())

    def exit_now(self) -> None:
        """Runs the cleanups, prints the line and ends the process with `status`."""
        self.mode = "hold"  # a second Ctrl-C meanwhile changes nothing
        for cleanup in reversed(self.cleanups):
            with contextlib.suppress(Exception):
                cleanup()
        self.say(self.message)
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        os._exit(self.status)


def _swallowed_at(frame) -> bool:
    """Whether an exception raised in `frame` would be printed and ignored: inside a garbage
    collection (JAX registers a gc callback; weakref callbacks run there too), a gc callback or a
    __del__."""
    if _collecting[0]:
        return True
    callbacks = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in callbacks or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _send_again(signum) -> None:
    main = threading.main_thread().ident
    timer = threading.Timer(RETRY_SECONDS, signal.pthread_kill, (main, signum))
    timer.daemon = True
    timer.start()


def entry(prog: str, module: str, argv=None) -> int:
    """An entry point's main (python -m mjx_imagine.X): the handler installed first, then the
    command's module imported (it loads JAX and MuJoCo) and its main(argv) run.

    MuJoCo's OpenGL is switched off unless the user chose one (MUJOCO_GL): our frames are drawn by
    render/raster.py, and `import mujoco` would otherwise import glfw, which starts a Python child to
    read its library's version; a Ctrl-C during that start-up left the child printing a
    BrokenPipeError traceback on our stderr after our one line (or its own KeyboardInterrupt, a
    terminal's Ctrl-C reaching the whole process group)."""
    os.environ.setdefault("MUJOCO_GL", "disable")
    with handled(prog):
        return importlib.import_module(module).main(argv)


def exit_with(status: int) -> None:
    """Ends an entry point's process with `status`: a Ctrl-C while Python shuts down changes nothing."""
    for s in SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    sys.exit(status)


def study(stop: Interrupt, work, line: str):
    """Runs a study command's work() (its checks done) with Ctrl-C raising in it; returns what
    work() returns, or after Ctrl-C prints `line` (what the output folder keeps) and returns None:
    the command then exits with stop.status."""
    stop.mode = "raise"
    try:
        result = work()
    except KeyboardInterrupt:
        stop.mode = "hold"
        stop.say(line)
        return None
    stop.mode = "hold"
    return result


@contextlib.contextmanager
def handled(prog: str):
    """Yields the command's Interrupt, its handler installed for SIGNALS for the duration (the one
    already installed if an entry point did so first; none outside the main thread)."""
    outer = getattr(signal.getsignal(signal.SIGINT), "__self__", None)
    if isinstance(outer, Interrupt):
        yield outer
        return
    stop = Interrupt(prog)
    try:
        # A signal ignored from the start stays ignored (a shell's background job ignores Ctrl-C).
        previous = {s: signal.signal(s, stop.handle) for s in SIGNALS
                    if signal.getsignal(s) is not signal.SIG_IGN}
    except ValueError:  # not the main thread: Ctrl-C is not ours to handle
        yield stop
        return
    gc.callbacks.insert(0, _track_collection)  # first, so that it knows before the others run
    try:
        yield stop
    finally:
        gc.callbacks.remove(_track_collection)
        _collecting[0] = False
        for s, handler in previous.items():
            signal.signal(s, handler)
