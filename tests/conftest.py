"""Shared fixtures: small terrains and one imagination per backend, built (and for mjx, compiled)
once per test module; and the suite's XLA settings, chosen before JAX starts."""

import atexit
import collections
import os
import shutil
import tempfile

# The suite's time is mostly XLA:CPU compiling MJX programs that then run for a few simulated
# seconds. Two flags trade a little of that run time for much of the compile time: XLA's older
# fusion emitters, and LLVM's first optimisation level instead of its third. The p = 64 rollout
# compiles in 9 s instead of 20 and runs as fast. Every result the tests pin bit for bit (the
# reference episodes, pairs.step against mjx.step) is the same under them; level 0 would compile
# faster still, but runs the physics 5x slower and changes the searches' arithmetic in the last bit.
# Flags rather than per-program options, so that they reach the commands and worker pools the tests
# start; the user's own XLA_FLAGS come after them and win. MJX_IMAGINE_TEST_COMPILE=default: XLA's
# defaults, as the library ships.
FAST_FLAGS = "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=1"
if os.environ.get("MJX_IMAGINE_TEST_COMPILE", "fast") != "default":
    os.environ["XLA_FLAGS"] = f"{FAST_FLAGS} {os.environ.get('XLA_FLAGS', '')}".strip()

# Warp's CPU kernels (the fused backend on Warp's CPU device, the warp backend's) compile at clang's
# first optimisation level rather than its second: the fused kernel compiles in 14 s instead of 19
# and runs a fifth slower, with the same results bit for bit (three courses, 256 candidates, on the
# 2-core CPU, 2026-12-22). This process only: the commands the tests start compile as the library
# ships. (A CUDA compile, which the same setting would slow, names its own level: test_fused.py.)
if os.environ.get("MJX_IMAGINE_TEST_COMPILE", "fast") != "default":
    try:
        import warp
    except ImportError:
        pass
    else:
        warp.config.optimization_level = 1

# One persistent compilation cache for the session, shared with the commands the tests start: they
# compile programs that this process (or an earlier command) has compiled. A cache the user set is
# used as it is; ours starts empty and goes at exit, so that every run of the suite starts cold.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="mjx_imagine-tests-xla-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax  # noqa: E402  (after the settings above: JAX reads them as it starts)
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mjx_imagine import terrain, world  # noqa: E402
from mjx_imagine.config import IMAGINED  # noqa: E402
from mjx_imagine.terrain import Obstacle, Terrain  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


@pytest.fixture(scope="session")
def flat():
    return terrain.generate("flat", 0, length=3.0)


@pytest.fixture(scope="session")
def obstacle():
    """A box and a sphere right in front of the robot: its limbs hit them within the first second."""
    return Terrain("rectangles", 0, 3.0, (Obstacle("box", 0.55, 0.12, (0.12, 0.12)),
                                          Obstacle("sphere", -0.6, 0.0, (0.2,))), name="obstacle")


@pytest.fixture(scope="session")
def trap():
    """Walls on both sides, too tall to climb: the robot cannot get anywhere."""
    return Terrain("rectangles", 0, 3.0, (Obstacle("box", -0.55, 1.0, (0.1, 1.0)),
                                          Obstacle("box", 0.55, 1.0, (0.1, 1.0))), name="trap")


def start_state(t, physics=IMAGINED):
    model = world.imagination_model(t, physics)
    return world.capture(world.start(model))


@pytest.fixture(scope="session")
def rates64():
    return np.random.default_rng(0).uniform(-6, 6, (64, 4))


def primitives(fn, *args) -> collections.Counter:
    """How often each primitive occurs in fn's jaxpr, nested jaxprs (loops, conditionals, calls)
    included."""
    counts = collections.Counter()

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            counts[eqn.primitive.name] += 1
            for p in eqn.params.values():
                for sub in p if isinstance(p, tuple) else (p,):
                    if hasattr(sub, "jaxpr"):
                        walk(sub.jaxpr)
                    elif hasattr(sub, "eqns"):
                        walk(sub)
    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return counts
