"""The three physics knobs (gravity, friction, viscosity) written into an imagination's models without
rebuilding them: the MjModel in place, the mjx.Model as new traced leaves (no recompilation).

MJX decides at put_model time whether fluid forces exist at all (its option's has_fluid_params is
static: density > 0 or viscosity > 0); an mjx model that must take a viscosity later keeps at least
VISCOSITY_FLOOR so that its fluid code stays compiled in."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from mjx_imagine.physics import mjx_model

VISCOSITY_FLOOR = 1e-6  # Pa s kept in an mjx imagination so that its fluid code stays compiled in


def set_knobs(model: mujoco.MjModel, gravity: float, friction: float, viscosity: float) -> None:
    """Writes the three knobs into an MjModel the way world.compile_world does."""
    model.opt.gravity[:] = (0.0, 0.0, -gravity)
    model.geom_friction[:, 0] = friction
    model.opt.viscosity = viscosity


def with_knobs(mx, knobs):
    """An mjx.Model with (gravity, friction, viscosity) = knobs (3,) in its traced leaves."""
    dtype = mx.opt.gravity.dtype
    knobs = jnp.asarray(knobs, dtype)
    zero = jnp.zeros((), dtype)
    return mx.tree_replace({
        "opt.gravity": jnp.stack([zero, zero, -knobs[0]]),
        "geom_friction": mx.geom_friction.at[:, 0].set(knobs[1].astype(mx.geom_friction.dtype)),
        "opt.viscosity": knobs[2].astype(mx.opt.viscosity.dtype),
    })


def replace_knobs(mx, knobs):
    """with_knobs outside jit, for keeps: the new leaves are committed to the old leaves' devices,
    since jit tells committed from uncommitted arguments apart and would compile again."""
    new = with_knobs(mx, knobs)
    put = lambda x, like: jax.device_put(x, like.sharding)  # noqa: E731
    return new.tree_replace({
        "opt.gravity": put(new.opt.gravity, mx.opt.gravity),
        "geom_friction": put(new.geom_friction, mx.geom_friction),
        "opt.viscosity": put(new.opt.viscosity, mx.opt.viscosity),
    })


def has_fluid(mx) -> bool:
    """Whether an mjx.Model was compiled with fluid forces (static: see the module docstring)."""
    return bool(getattr(mjx_model.impl(mx.opt), "has_fluid_params", True))
