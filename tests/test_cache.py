"""The command-line tools' persistent compilation cache (cli/cache.py): where it lives, a second run
that reads its programs back, and caches that can't be written or are damaged."""

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

from mjx_imagine.cli import cache

PLAN = [sys.executable, "-m", "mjx_imagine.plan", "--terrain", "flat", "-g", "1", "-p", "4",
        "--max-seconds", "1"]
COMPILE_LINE = re.compile(r"compiling the imagination for p = 4 \.\.\. (\d+) s(.*)")


def env_with(**changes):
    """This environment with changes (None removes a variable); the suite's own JAX cache
    (conftest.py) is removed unless named, so that the commands find the one under test."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    for k, v in changes.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = str(v)
    return env


def plan(out, backend="mjx", **env):
    r = subprocess.run(PLAN + ["--backend", backend, "--out", str(out)], capture_output=True,
                       text=True, env=env_with(**env))
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert json.loads((out / "run.json").read_text())["moves"]
    return r.stderr


def compile_line(stderr):
    found = [COMPILE_LINE.search(line) for line in stderr.splitlines()]
    found = [m for m in found if m]
    assert len(found) == 1, stderr
    return int(found[0].group(1)), found[0].group(2)


def entries(folder):
    return sorted(pathlib.Path(folder).glob("*-cache"))


def test_where_the_cache_lives(tmp_path):
    home = pathlib.Path.home()
    assert cache.cache_dir({}) == home / ".cache" / "mjx_imagine"
    assert cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "mjx_imagine"
    assert cache.cache_dir({"XDG_CACHE_HOME": "relative/dir"}) == home / ".cache" / "mjx_imagine"
    assert cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path), cache.ENV: "/x/y"}) == pathlib.Path("/x/y")
    assert cache.cache_dir({"JAX_COMPILATION_CACHE_DIR": "/j", "XDG_CACHE_HOME": str(tmp_path)}) == \
        pathlib.Path("/j")
    assert cache.cache_dir({"JAX_COMPILATION_CACHE_DIR": "/j", cache.ENV: "/m"}) == pathlib.Path("/m")
    for off in ("off", "OFF", " off "):
        assert cache.cache_dir({cache.ENV: off, "JAX_COMPILATION_CACHE_DIR": "/j"}) is None


def test_the_compile_line_says_what_came_from_the_cache():
    assert cache.describe((3, 1), (3, 1)) == ""
    assert cache.describe((3, 1), (6, 1)) == ""
    assert cache.describe((3, 1), (6, 4)) == " (from the cache)"
    assert cache.describe((0, 0), (3, 2)) == " (2 of 3 programs from the cache)"


def test_by_default_the_cache_is_the_users_and_off_turns_it_off(tmp_path):
    # The cpu backend compiles its search's small programs: enough to see the folder fill.
    plan(tmp_path / "a", "cpu", XDG_CACHE_HOME=tmp_path / "xdg", MJX_IMAGINE_CACHE_DIR=None)
    assert entries(tmp_path / "xdg" / "mjx_imagine")
    plan(tmp_path / "b", "cpu", XDG_CACHE_HOME=tmp_path / "off-xdg", MJX_IMAGINE_CACHE_DIR="off")
    assert not (tmp_path / "off-xdg").exists()


def test_a_cache_that_cant_be_written_costs_one_warning_line(tmp_path):
    # Root writes wherever file modes forbid it; nothing can be made under /proc.
    err = plan(tmp_path / "a", "cpu", MJX_IMAGINE_CACHE_DIR="/proc/mjx_imagine-cache")
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "/proc/mjx_imagine-cache can't be written" in warnings[0], err


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two mjx runs of one small command on one cache folder, cold and warm -> (folder, stderr of
    each)."""
    tmp = tmp_path_factory.mktemp("cache")
    folder = tmp / "xla"
    return folder, (plan(tmp / "1", MJX_IMAGINE_CACHE_DIR=folder), plan(tmp / "2", MJX_IMAGINE_CACHE_DIR=folder))


def test_a_second_run_reads_its_programs_back(runs):
    folder, (cold, warm) = runs
    (first, said_first), (second, said_second) = compile_line(cold), compile_line(warm)
    assert said_first == "" and said_second == " (from the cache)"
    assert second <= first / 2, (first, second)
    assert "warning" not in cold + warm


def test_a_damaged_cache_costs_a_compile_and_one_warning_line_and_is_mended(tmp_path):
    from jax._src.compilation_cache import decompress_executable

    # The cpu backend's search programs: the same handling as mjx's, in seconds, not a minute.
    folder = tmp_path / "xla"
    plan(tmp_path / "1", "cpu", MJX_IMAGINE_CACHE_DIR=folder)
    damaged = entries(folder)
    assert damaged
    for entry in damaged:
        entry.write_bytes(b"not a compiled program")
    again = plan(tmp_path / "2", "cpu", MJX_IMAGINE_CACHE_DIR=folder)
    warnings = [line for line in again.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "damaged entries, removed" in warnings[0], again
    # Compiled, not read back: the damaged entries were written anew by the compile that followed.
    for entry in damaged:
        decompress_executable(entry.read_bytes())