"""The command-line tools' persistent compilation cache: a program XLA compiled once is read back from
disk by every later command that needs it (JAX's persistent compilation cache).

    cache.configure(PROG)   # once, in each command that compiles, before its first compile

Where it lives, first match wins: MJX_IMAGINE_CACHE_DIR=PATH (MJX_IMAGINE_CACHE_DIR=off: no cache);
JAX's own JAX_COMPILATION_CACHE_DIR, when the user (or the test suite) set one; else
$XDG_CACHE_HOME/mjx_imagine, else ~/.cache/mjx_imagine. Every program is cached, however small or
quick to compile (minimum compile time 0, no minimum size), unless JAX's own variables for those say
otherwise: the planning cycle's program is one of a handful per command, and a second run should
find them all.

A cache is a convenience, never a reason to fail: a folder that can't be written, or an entry that
can't be read back (damaged, or from another build of XLA), costs a compile and one warning line on
stderr for the whole command. A damaged entry is removed when it is met, so the compile that follows
writes it anew.

Nothing happens at import: only the command-line entry points call configure(), so that a library
user's JAX settings are theirs alone.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import sys
import tempfile
import warnings

ENV = "MJX_IMAGINE_CACHE_DIR"
OFF = "off"
# JAX's own words for a cache entry it could not read or write (jax._src.compiler warns with them).
_JAX_CACHE_WARNING = "persistent compilation cache"

_counts = {"requests": 0, "hits": 0}
_state: dict = {"listening": False, "warned": False, "path": None, "prog": "mjx_imagine",
                "deferring": False, "held": None}


def cache_dir(environ=None) -> pathlib.Path | None:
    """The cache folder the environment asks for (see the module docstring), or None for none."""
    environ = os.environ if environ is None else environ
    value = environ.get(ENV, "").strip()
    if value.lower() == OFF:
        return None
    if value:
        return pathlib.Path(value).expanduser()
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return pathlib.Path(environ["JAX_COMPILATION_CACHE_DIR"]).expanduser()
    xdg = environ.get("XDG_CACHE_HOME", "")
    # The XDG rule: a relative XDG_CACHE_HOME is ignored.
    base = pathlib.Path(xdg) if xdg and os.path.isabs(xdg) else pathlib.Path.home() / ".cache"
    return base / "mjx_imagine"


def _warn_once(message: str) -> None:
    """The command's one cache warning line (held back while a progress line is open: deferred)."""
    if _state["warned"]:
        return
    _state["warned"] = True
    if _state["deferring"]:
        _state["held"] = message
    else:
        print(f"{_state['prog']}: warning: {message}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def deferred():
    """Holds the warning line back until the block ends (a compile line is open on stderr)."""
    _state["deferring"] = True
    try:
        yield
    finally:
        _state["deferring"] = False
        held, _state["held"] = _state["held"], None
        if held is not None:
            print(f"{_state['prog']}: warning: {held}", file=sys.stderr, flush=True)


def _number(environ, name: str, default, kind):
    try:
        return kind(environ.get(name, default))
    except ValueError:
        return default


def _writable(path: pathlib.Path) -> str | None:
    """None if files can be made in path (made if missing), else why not."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-check-"):
            pass
    except OSError as e:
        return e.strerror or type(e).__name__
    return None


def _remove_damaged(path: pathlib.Path) -> int:
    """Removes the entries in path that no longer decompress; returns how many. JAX never replaces
    an entry it finds on disk, so a damaged one would otherwise cost a compile on every run."""
    try:
        from jax._src.compilation_cache import decompress_executable
    except ImportError:  # another JAX: leave the folder as it is
        return 0
    removed = 0
    for entry in path.glob("*-cache"):
        try:
            decompress_executable(entry.read_bytes())
        except OSError:
            continue
        except Exception:  # noqa: BLE001 - whatever the decompressor raises on bad bytes
            try:
                entry.unlink()
                removed += 1
            except OSError:
                pass
    return removed


def _show(original):
    def show(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if _JAX_CACHE_WARNING not in text:
            return original(message, category, filename, lineno, file, line)
        path = _state["path"]
        if "reading" in text and path is not None:
            removed = _remove_damaged(path)
            _warn_once(f"the compilation cache in {path} held {removed} damaged entries, removed; "
                       "compiled anew" if removed else
                       f"the compilation cache in {path} held an entry this JAX could not load; "
                       "compiled anew")
        else:
            _warn_once(f"the compilation cache in {path} could not be written "
                       f"({text.rsplit(': ', 1)[-1][:120]}); compiled without it")
    return show


def _count(event: str, **kwargs) -> None:
    if event == "/jax/compilation_cache/compile_requests_use_cache":
        _counts["requests"] += 1
    elif event == "/jax/compilation_cache/cache_hits":
        _counts["hits"] += 1


def configure(prog: str = "mjx_imagine", environ=None) -> pathlib.Path | None:
    """Turns the persistent compilation cache on (or off) for this process, before its first
    compile; returns the folder in use, or None. prog names the command in the warning line."""
    import jax

    environ = os.environ if environ is None else environ
    _state["prog"] = prog
    if not _state["listening"]:
        _state["listening"] = True
        jax.monitoring.register_event_listener(_count)
        warnings.showwarning = _show(warnings.showwarning)
    path = cache_dir(environ)
    if path is not None:
        why = _writable(path)
        if why is not None:
            _warn_once(f"the compilation cache in {path} can't be written ({why}); compiling without it")
            path = None
    _state["path"] = path
    # JAX's own variables too, so that the worker processes a command starts (trials' pool, a local
    # Ray instance) read the same settings as they import JAX.
    settings = {"JAX_ENABLE_COMPILATION_CACHE": path is not None}
    if path is not None:
        settings |= {
            "JAX_COMPILATION_CACHE_DIR": str(path),
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS":
                _number(environ, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", 0.0, float),
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES":
                _number(environ, "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", -1, int)}
    for name, value in settings.items():
        jax.config.update(name.lower(), value)
        environ[name] = str(value).lower() if isinstance(value, bool) else str(value)
    return path


def holds_programs(environ=None) -> bool:
    """Whether the cache folder the environment asks for holds compiled programs (looked at, not
    made: no side effect), so that auto can count a compile as cached."""
    path = cache_dir(environ)
    try:
        return path is not None and any(path.glob("*-cache"))
    except OSError:
        return False


def counts() -> tuple[int, int]:
    """(programs compiled or read back through the cache, of them read back) so far."""
    return _counts["requests"], _counts["hits"]


def describe(before: tuple[int, int], after: tuple[int, int]) -> str:
    """What came from the cache between two counts(): "" (nothing), " (from the cache)" (every
    program) or " (2 of 3 programs from the cache)"."""
    n, hits = after[0] - before[0], after[1] - before[1]
    if hits <= 0:
        return ""
    return " (from the cache)" if hits >= n else f" ({hits} of {n} programs from the cache)"
