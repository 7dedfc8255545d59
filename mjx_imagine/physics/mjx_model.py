"""MJX itself: imported quietly, the imagination's MjModel put on the accelerator, and the one door to
MJX's internals: which implementation a model or data is on (is_warp), the implementation's own
fields (impl, with_impl, contact: MJX keeps them in a private `_impl`) and the private collision
driver that pairs.py rebuilds the collision stage from (collision_driver). Nothing else in the
package reads them, so a change in MJX's internals is met here."""

from __future__ import annotations

import contextlib
import io

import mujoco

from mjx_imagine.config import Physics


def import_mjx():
    """mujoco.mjx without the "Failed to import warp" lines it prints when warp-lang is absent."""
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def is_warp(x) -> bool:
    """Whether an mjx.Model or mjx.Data is on MJX's Warp implementation (MuJoCo Warp)."""
    return getattr(getattr(x, "impl", None), "value", None) == "warp"


def impl(x):
    """The implementation's own fields of an mjx.Model's opt or an mjx.Data (contacts, constraint
    rows, MuJoCo Warp's buffer sizes and counts; MJX's private `_impl`), None where x has none."""
    return getattr(x, "_impl", None)


def with_impl(x, **fields):
    """x with those of its implementation's fields replaced (an mjx.Model's opt, an mjx.Data)."""
    return x.replace(_impl=x._impl.replace(**fields))


def contact(d):
    """d's contacts: the implementation's on MJX's JAX implementation, d.contact where it has none."""
    own = impl(d)
    return own.contact if own is not None and hasattr(own, "contact") else d.contact


def collision_driver():
    """mujoco.mjx._src.collision_driver: MJX's collision stage, whose groups and functions are not
    exported (pairs.py caps its groups); imported on first use, as MJX itself."""
    import_mjx()
    from mujoco.mjx._src import collision_driver as driver

    return driver


def put_model(model: mujoco.MjModel, physics: Physics | None = None):
    """The imagination on the accelerator: mjx.Model (float32 unless jax_enable_x64), with MJX's own
    solver effort where `physics` names one (Physics.mjx_solver)."""
    mx = import_mjx().put_model(model, impl="jax")
    if physics is not None and physics.mjx_solver:
        it, ls = physics.mjx_solver
        mx = mx.replace(opt=mx.opt.replace(iterations=it, ls_iterations=ls))
    return mx
